"""Help formatting and argument parsing shared by the command lines (gran, protocols.*,
probes.*).

:class:`HelpFormatter` adds "(default: X)" to the help of every option whose help text does
not already state its default, and keeps the description's paragraphs. :func:`use` gives a
parser and its subcommands that formatter and the number parsing below. :func:`iter_options`
lists the options of a parser and of its subcommands (used by the tests that check that every
option has a help text with its default).

Numbers as option values: argparse takes ``--pressure -1e4`` for two options, since its
test of a negative number (``-\\d+$|-\\d*\\.\\d+$``) knows no exponent; the parsers of
:func:`use` take every number argparse's float() reads, exponents included
(:data:`NEGATIVE_NUMBER`), so that the value check of the option says what is wrong.
:func:`integer` is the ``type=`` of integer options: it accepts "100000", "1e5" and
"1.0e5" (integral values), and refuses "1.5" naming it.
"""

from __future__ import annotations

import argparse
import math
import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Iterator

#: what the parsers of :func:`use` read as a negative number rather than an option
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-inf(inity)?$", re.IGNORECASE)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions kept as written; "(default: X)" appended where the help lacks it;
    the hidden aliases of an option (:func:`hide_alias`) left out of the help."""

    def _get_help_string(self, action):
        h = action.help or ""
        if (
            h is argparse.SUPPRESS
            or "default" in h.lower()
            or not action.option_strings
            or action.required
            or action.default in (None, False, argparse.SUPPRESS)
        ):
            return h
        return h + " (default: %(default)s)"

    def _format_action_invocation(self, action):
        hidden = getattr(action, "hidden_aliases", ())
        if not hidden:
            return super()._format_action_invocation(action)
        shown = [o for o in action.option_strings if o not in hidden]
        import copy

        a = copy.copy(action)
        a.option_strings = shown
        return super()._format_action_invocation(a)


def hide_alias(action: argparse.Action, *aliases: str) -> argparse.Action:
    """Keep ``aliases`` (older spellings of an option) accepted but out of the help."""
    action.hidden_aliases = tuple(aliases)
    return action


def integer(text: str) -> int:
    """``type=`` of integer options: "100000", "1e5", "1.0e5" -> 100000; a value that is
    not an integer ("1.5", "abc") is refused with its text."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not math.isfinite(v) or v != int(v):
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
    return int(v)


integer.__name__ = "integer"  # argparse names the type in its messages


def iter_options(
    parser: argparse.ArgumentParser, prefix: str = ""
) -> Iterator[tuple[str, argparse.Action]]:
    """(command, action) for every option of ``parser`` and of its subcommands."""
    name = prefix or parser.prog
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub, p in a.choices.items():
                yield from iter_options(p, f"{name} {sub}")
        elif not isinstance(a, argparse._HelpAction):
            yield name, a


def numbers(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Let ``parser`` read "-1e4" (any negative number) as an option's value."""
    parser._negative_number_matcher = NEGATIVE_NUMBER
    return parser


def use(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give ``parser`` and its subcommands the :class:`HelpFormatter` and the number
    parsing of :func:`numbers`; returns it."""
    parser.formatter_class = HelpFormatter
    numbers(parser)
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for p in a.choices.values():
                use(p)
    return parser
