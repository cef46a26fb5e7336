"""Help formatting shared by the command lines (gran, protocols.*, probes.*).

:class:`HelpFormatter` adds "(default: X)" to the help of every option whose help text does
not already state its default, and keeps the description's paragraphs. :func:`iter_options`
lists the options of a parser and of its subcommands (used by the tests that check that every
option has a help text with its default).
"""
from __future__ import annotations

import argparse


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions kept as written; "(default: X)" appended where the help lacks it."""

    def _get_help_string(self, action):
        h = action.help or ""
        if (h is argparse.SUPPRESS or "default" in h.lower() or not action.option_strings
                or action.required or action.default in (None, False, argparse.SUPPRESS)):
            return h
        return h + " (default: %(default)s)"


def iter_options(parser: argparse.ArgumentParser, prefix: str = ""):
    """(command, action) for every option of ``parser`` and of its subcommands."""
    name = prefix or parser.prog
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub, p in a.choices.items():
                yield from iter_options(p, f"{name} {sub}")
        elif not isinstance(a, argparse._HelpAction):
            yield name, a


def use(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give ``parser`` and its subcommands the :class:`HelpFormatter`; returns it."""
    parser.formatter_class = HelpFormatter
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for p in a.choices.values():
                use(p)
    return parser
