"""Griffe extension of the API reference (mkdocs.yml): the docstrings of openmm-gran are
prose with reStructuredText roles (``:func:`x```) and brackets (``[, the strains]``,
``[Roux-review]``); they are shown as Markdown with the roles made code and the brackets
escaped, so that no bracket is taken for a cross-reference."""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:func|class|mod|meth|attr|data|obj|exc|ref|const):`~?([^`]+)`")


def prose(text: str) -> str:
    """The docstring ``text`` as Markdown: roles -> code, every '[' escaped outside code."""
    text = ROLE.sub(r"`\1`", text)
    out, code = [], False
    for part in re.split(r"(`+)", text):
        if part.startswith("`"):
            code = not code
            out.append(part)
        else:
            out.append(part if code else part.replace("[", r"\["))
    return "".join(out)


class ProseDocstrings(griffe.Extension):
    def on_object(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = prose(obj.docstring.value)
