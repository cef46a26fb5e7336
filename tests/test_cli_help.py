"""Every option of every command has a help text, and the help states the default."""

from __future__ import annotations

import argparse
import importlib

import pytest

from openmm_gran.cli.arguments import HelpFormatter, iter_options

COMMANDS = [
    "openmm_gran.cli.gran",
    "openmm_gran.bench",
    "protocols.assemble",
    "protocols.triaxial",
    "protocols.isotropic",
    "protocols.oedometric",
    "protocols.equilibrate",
    "protocols.study",
    "probes.moduli",
    "probes.fluctuation",
    "probes.modes",
    "probes.indeterminacy",
    "probes.stress_probes",
    "probes.quasi_elastic",
    "openmm_gran.analysis.fabric",
    "probes.strain_probes",
]


def parser_of(module):
    m = importlib.import_module(module)
    if hasattr(m, "build_parser"):
        return m.build_parser()
    # commands that build their parser inside main(): capture it
    captured = {}
    real = argparse.ArgumentParser.parse_args

    def grab(self, *a, **k):
        captured["p"] = self
        raise SystemExit(0)

    argparse.ArgumentParser.parse_args = grab
    try:
        with pytest.raises(SystemExit):
            m.main([])
    finally:
        argparse.ArgumentParser.parse_args = real
    return captured["p"]


@pytest.mark.parametrize("module", COMMANDS)
def test_every_option_has_help_with_default(module):
    p = parser_of(module)
    missing, no_default = [], []
    for cmd, a in iter_options(p):
        if not a.help:
            missing.append(f"{cmd} {a.option_strings or a.dest}")
            continue
        if a.option_strings and not a.required and a.default not in (None, False):
            text = HelpFormatter("x")._get_help_string(a)
            if "default" not in text.lower():
                no_default.append(f"{cmd} {a.option_strings}")
    assert not missing, "options without help: " + ", ".join(missing)
    assert not no_default, "help without default: " + ", ".join(no_default)
    # the help renders (a stray % in a text would raise here), defaults filled in
    assert "usage:" in p.format_help()


def test_triaxial_axial_strain_shown_as_required():
    from protocols.triaxial import build_parser

    usage = build_parser().format_usage()
    assert "(--axial-strain E | --stress-controlled)" in usage
