"""docs/OUTPUTS.md and the JSON the commands print agree (keys of gran info and
probes.moduli, both directions)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from helpers import data_file

DOC = Path(__file__).resolve().parents[1] / "docs" / "OUTPUTS.md"


def documented_keys(heading: str) -> set:
    text = DOC.read_text()
    part = text.split(heading, 1)[1].split("\n## ", 1)[0]
    keys = set()
    for line in part.splitlines():
        if line.startswith("| `"):
            keys |= set(re.findall(r"`([A-Za-z_0-9]+)`", line.split("|")[1]))
    return keys


def test_gran_info_keys_documented(capsys):
    from openmm_gran.cli.gran import main

    assert main(["info", str(data_file("dense_500.h5")), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    doc = documented_keys("## `gran info STATE.h5 --json`")
    assert set(out) == doc, (set(out) - doc, doc - set(out))


def test_moduli_keys_documented(capsys):
    from probes.moduli import main

    assert main([str(data_file("dense_500.h5")), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    doc = documented_keys("## `python -m probes.moduli STATE.h5 --json`")
    assert set(out) - doc == set(), set(out) - doc
    assert doc - set(out) <= {"rrd"}, doc - set(out)
