"""The reproductions of ``python -m protocols.reproduce NAME``, one module per result
group of the references (docs/REPRODUCTIONS.md), each a list of protocol steps
(:mod:`~protocols.reproductions.steps`)."""

from __future__ import annotations
