"""The documentation site's machinery (docs/hooks.py, docs/griffe_prose.py): the tutorial
cells, the section includes and their links, the links out of docs/, the gallery, the
public names the API pages must show, the escaping of the docstrings. The build itself
(`mkdocs build --strict`, tutorials run) is CI's, not a test's."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "docs" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


hooks = _load("hooks")


def test_cells_split_text_and_code():
    src = (
        '"""# Title\n\nIntro."""\n\n# %%\nimport os\n\n'
        "# %%\n# ## Step\n#\n# text\nx = 1\n# a code comment\n"
    )
    doc, cells, starts = hooks.split_cells(src)
    assert doc == "# Title\n\nIntro."
    assert cells == [("", "import os"), ("## Step\n\ntext", "x = 1\n# a code comment")]
    assert starts == [6, 12]  # the lines of `import os` and `x = 1`


def test_cells_run_capture_output_and_figures(tmp_path):
    script = tmp_path / "t.py"
    script.write_text('"""# T"""\n# %%\nprint(6 * 7)\n# %%\nopen("f.png", "wb").write(b"x")\n')
    work = tmp_path / "w"
    work.mkdir()
    r = hooks.run_cells(script, work)
    assert [c["output"] for c in r["cells"]] == ["42\n", ""]
    assert [c["figures"] for c in r["cells"]] == [[], ["f.png"]]
    md = hooks.tutorial_markdown("t", r)
    assert "```text" in md and "42" in md and "![f.png](t/f.png)" in md


def test_a_failing_tutorial_fails(tmp_path):
    script = tmp_path / "bad.py"
    script.write_text('"""# Bad"""\n# %%\nraise ValueError("broken tutorial")\n')
    with pytest.raises(RuntimeError, match="broken tutorial") as err:
        hooks.run_tutorial(script, tmp_path)
    assert 'bad.py", line 3' in str(err.value)  # the traceback points at the script


def test_section_stops_at_same_level_and_ignores_code_fences():
    text = "# A\n## B\nb\n```\n# not a heading\n```\n### B1\nb1\n## C\nc\n"
    assert hooks.section(text, "B") == "## B\nb\n```\n# not a heading\n```\n### B1\nb1"
    with pytest.raises(KeyError):
        hooks.section(text, "D")


def test_links_rebased_for_the_including_page():
    text = "see [F](FORMATS.md#x), ![f](figures/a.png), [w](https://x.org/a.md), [s](#s)"
    out = hooks.rebase_links(text, "ENGINE.md", "concepts/time-step.md")
    assert out == (
        "see [F](../FORMATS.md#x), ![f](../figures/a.png), [w](https://x.org/a.md), [s](#s)"
    )


def test_links_out_of_docs_go_to_the_repository():
    text = "[d](../data/README.md) [e](ENGINE.md)"
    out = hooks.outside_links(text, "OVERVIEW.md", "https://github.com/o/r")
    assert out == "[d](https://github.com/o/r/blob/main/data/README.md) [e](ENGINE.md)"


def test_gallery_has_every_repro_figure_linked_to_its_section():
    figs = sorted((ROOT / "docs" / "figures").glob("repro-*.png"))
    md = hooks.gallery("figures/repro-*.png", "gallery.md")
    for f in figs:
        assert f"](figures/{f.name})" in md
    assert md.count("## repro-") == len(figs)
    assert "(REPRODUCTIONS.md#" in md


def test_public_members_are_the_module_own():
    names = hooks.public_members("openmm_gran.bench")
    assert {"main", "state_file", "build_parser", "tile", "measure"} <= set(names)
    assert "Path" not in names and "State" not in names and "_ratios" not in names
    assert "openmm_gran.bench" in hooks.public_modules("openmm_gran")
    assert not [m for m in hooks.public_modules("probes") if "._" in m]


def test_docstring_brackets_escaped_outside_code():
    prose = _load("griffe_prose").prose
    assert (
        prose("u~ [, the strains] :func:`probes.pin` ``a[0]``")
        == r"u~ \[, the strains] `probes.pin` ``a[0]``"
    )
