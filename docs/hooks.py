"""MkDocs hooks of the documentation site (mkdocs.yml `hooks:`).

* **Tutorials.** Every docs/tutorials/*.py is run, in a fresh temporary directory with
  one engine thread, when the site is built, and becomes the page tutorials/NAME.md: the
  module docstring, then each cell (a ``# %%`` line, its comment lines as Markdown, its
  code) with what the cell printed and the figures it wrote. A tutorial that raises
  fails the build. The CPU time of each run is logged and written on its page.
* **Includes.** A line ``<!-- include FILE -->`` or ``<!-- include FILE#Heading -->``
  (FILE relative to docs/) is replaced by that file, or by the section of FILE whose
  heading starts with "Heading" (up to the next heading of the same or a higher level),
  its relative links rewritten for the including page. The concept pages and the gallery
  are made of the sections of the existing pages, so that those stay the one source.
* **Links out of docs/.** A relative link that leaves docs/ (``../bench/...``) becomes a
  link to the file in the repository (``repo_url``/blob/main/...).
* **API reference.** api/openmm_gran.md, api/probes.md, api/protocols.md are generated:
  one mkdocstrings block per public module. After rendering, every public function and
  class defined in a module must appear on its page, or the build fails.

Run one tutorial by hand as the build does: ``python docs/hooks.py docs/tutorials/X.py OUT``.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import json
import logging
import os
import pkgutil
import posixpath
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

log = logging.getLogger("mkdocs.hooks.openmm_gran")
DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
PACKAGES = ("openmm_gran", "probes", "protocols")
TUTORIAL_TIMEOUT = 900  # s of wall time per tutorial (a loaded 2-core machine is slow)
_RESULTS: dict[str, dict] = {}  # tutorial name -> cells and outputs, per build
_API_MODULES: dict[str, list[str]] = {}  # API page -> the modules documented on it


# ============================================================== tutorials: the runner
def split_cells(source: str) -> tuple[str, list[tuple[str, str]]]:
    """(docstring, [(markdown, code)], [line of each cell's code]) of a tutorial script:
    cells start at ``# %%`` lines; a cell's leading comment lines (``# text``) are its
    Markdown."""
    tree = ast.parse(source)
    doc = ast.get_docstring(tree) or ""
    lines = source.splitlines()
    body_start = tree.body[0].end_lineno if doc else 0  # the line after the docstring
    cells, cur = [], None
    for no, ln in enumerate(lines[body_start:], body_start + 1):
        if ln.strip() == "# %%":
            cur = [[], [], no + 1]
            cells.append(cur)
        elif cur is None:
            continue
        elif not cur[1] and (ln.startswith("# ") or ln == "#"):
            cur[0].append(ln[2:])
            cur[2] = no + 1
        else:
            cur[1].append(ln)
    cells = [(m, c, start + _leading_blank(c)) for m, c, start in cells]
    return (
        doc,
        [("\n".join(m), "\n".join(c).strip("\n")) for m, c, _ in cells],
        [start for _, _, start in cells],
    )


def _leading_blank(code_lines: list[str]) -> int:
    return next((k for k, ln in enumerate(code_lines) if ln.strip()), 0)


def run_cells(script: Path, workdir: Path) -> dict:
    """Execute the cells of ``script`` in ``workdir`` in this process, capturing what each
    prints and the files it makes; the CPU time includes the commands it ran."""
    import contextlib
    import io

    doc, cells, starts = split_cells(script.read_text())
    os.chdir(workdir)
    namespace = {"__name__": "__main__", "__file__": str(script)}
    out, t0 = [], time.perf_counter()
    for (md, code), start in zip(cells, starts):
        before = {p for p in workdir.rglob("*")}
        buf = io.StringIO()
        # the code at its own lines of the script, so that a traceback points there
        source = "\n" * (start - 1) + (code or "pass")
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            exec(compile(source, str(script), "exec"), namespace)
        made = sorted(
            str(p.relative_to(workdir)) for p in workdir.rglob("*.png") if p not in before
        )
        out.append({"markdown": md, "code": code, "output": buf.getvalue(), "figures": made})
    ru = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    cpu = sum(r.ru_utime + r.ru_stime for r in ru)
    return {"doc": doc, "cells": out, "cpu_seconds": cpu, "wall_seconds": time.perf_counter() - t0}


def run_tutorial(script: Path, workdir: Path) -> dict:
    """Run ``script`` as the build does (a fresh interpreter, one engine thread, the
    repository first on the path); RuntimeError with its traceback when it fails."""
    env = dict(
        os.environ,
        OPENMM_GRAN_THREADS="1",
        NUMBA_NUM_THREADS="1",
        MPLBACKEND="Agg",
        OMP_NUM_THREADS="1",
        PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]),
    )
    res = workdir / "_result.json"
    p = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), str(script), str(workdir), str(res)],
        env=env,
        capture_output=True,
        text=True,
        timeout=TUTORIAL_TIMEOUT,
    )
    if p.returncode != 0 or not res.exists():
        raise RuntimeError(
            f"tutorial {script.name} failed (exit {p.returncode}):\n"
            f"{p.stdout[-3000:]}{p.stderr[-3000:]}"
        )
    return json.loads(res.read_text())


def tutorial_markdown(name: str, r: dict) -> str:
    """The page of a tutorial: its docstring, each cell's text, code, output, figures."""
    parts = [
        r["doc"],
        "",
        f"*This page was made by running [`{name}.py`]({name}.py) when the site was "
        f"built: {r['cpu_seconds']:.0f} s of CPU, {r['wall_seconds']:.0f} s wall.*",
        "",
    ]
    shown = "".join(c["markdown"] for c in r["cells"])
    for c in r["cells"]:
        md = c["markdown"]
        for fig in {f for cc in r["cells"] for f in cc["figures"]}:
            md = md.replace(f"]({fig})", f"]({name}/{fig})")
        if md.strip():
            parts += [md, ""]
        if c["code"].strip():
            parts += ["```python", c["code"], "```", ""]
        if c["output"].strip():
            parts += ['```text title="output"', c["output"].rstrip(), "```", ""]
        # a figure the text does not show is shown after the cell that made it
        parts += [f"![{fig}]({name}/{fig})\n" for fig in c["figures"] if f"]({fig})" not in shown]
    return "\n".join(parts)


def _run_tutorials(config) -> None:
    scripts = sorted((DOCS / "tutorials").glob("*.py"))
    total = 0.0
    for script in scripts:
        work = Path(tempfile.mkdtemp(prefix=f"gran-docs-{script.stem}-"))
        try:
            t = time.perf_counter()
            r = run_tutorial(script, work)
            figs = {}
            for c in r["cells"]:
                for fig in c["figures"]:
                    figs[fig] = (work / fig).read_bytes()
            r["figure_bytes"] = figs
            _RESULTS[script.stem] = r
            total += r["cpu_seconds"]
            log.info(
                f"tutorial {script.name}: {r['cpu_seconds']:.1f} s CPU, "
                f"{time.perf_counter() - t:.1f} s wall"
            )
        finally:
            shutil.rmtree(work, ignore_errors=True)
    log.info(f"tutorials: {len(scripts)} run, {total:.1f} s CPU in all")


# ============================================================== API reference
def public_modules(package: str) -> list[str]:
    """The importable modules of ``package`` whose names have no leading underscore."""
    pkg = importlib.import_module(package)
    names = [package]
    for m in pkgutil.walk_packages(pkg.__path__, package + "."):
        if not any(part.startswith("_") for part in m.name.split(".")):
            names.append(m.name)
    return sorted(names)


def public_members(module: str) -> list[str]:
    """Functions and classes defined in ``module`` (not imported into it) without a
    leading underscore: what its API page must show."""
    mod = importlib.import_module(module)
    out = []
    for name, obj in vars(mod).items():
        if name.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj)):
            continue
        if getattr(obj, "__module__", None) == module:
            out.append(name)
    return sorted(out)


def api_markdown(package: str) -> str:
    mods = public_modules(package)
    _API_MODULES[f"api/{package}.md"] = mods
    doc = (importlib.import_module(package).__doc__ or "").strip().split("\n\n")[0]
    parts = [
        f"# `{package}`",
        "",
        doc,
        "",
        "Generated from the docstrings. Units are SI unless a docstring says "
        "otherwise; in 2D, stresses and stiffnesses are in N/m.",
        "",
    ]
    parts += [f"- [`{m}`](#{m})" for m in mods] + [""]
    parts += [f"::: {m}" for m in mods]
    return "\n\n".join(parts) + "\n"


def _check_api_page(page, html: str) -> None:
    missing = []
    for mod in _API_MODULES.get(page.file.src_uri, []):
        for name in public_members(mod):
            if f'id="{mod}.{name}"' not in html:
                missing.append(f"{mod}.{name}")
    if missing:
        raise RuntimeError(
            f"{page.file.src_uri}: public names missing from the API "
            f"reference: {', '.join(missing)}"
        )


# ============================================================== includes and links
INCLUDE = re.compile(r"^<!-- include (\S+?)(?:#(.+?))? -->\s*$", re.M)
LINK = re.compile(r"(!?\[[^\]]*\]\()([^)\s]+)(\))")


def section(text: str, heading: str) -> str:
    """The section of ``text`` whose heading starts with ``heading``, to the next heading
    of the same or a higher level; KeyError when there is none."""
    lines = text.splitlines()
    fence = False
    for i, ln in enumerate(lines):
        fence ^= ln.startswith("```")
        m = re.match(r"(#+) (.*)", ln) if not fence else None
        if m and m.group(2).startswith(heading):
            level, out = len(m.group(1)), [ln]
            for ln2 in lines[i + 1 :]:
                fence ^= ln2.startswith("```")
                m2 = re.match(r"(#+) ", ln2) if not fence else None
                if m2 and len(m2.group(1)) <= level:
                    break
                out.append(ln2)
            return "\n".join(out)
    raise KeyError(heading)


def rebase_links(text: str, src: str, dst: str) -> str:
    """Relative links of docs/``src`` rewritten for the page docs/``dst``."""

    def fix(m):
        target = m.group(2)
        if re.match(r"[a-z]+:|#|/", target):
            return m.group(0)
        path, _, anchor = target.partition("#")
        full = posixpath.normpath(posixpath.join(posixpath.dirname(src), path))
        new = posixpath.relpath(full, posixpath.dirname(dst) or ".")
        return m.group(1) + new + ("#" + anchor if anchor else "") + m.group(3)

    return LINK.sub(fix, text)


def outside_links(text: str, page_uri: str, repo: str) -> str:
    """Relative links that leave docs/ point to the file in the repository."""

    def fix(m):
        target = m.group(2)
        if re.match(r"[a-z]+:|#|/", target):
            return m.group(0)
        full = posixpath.normpath(posixpath.join(posixpath.dirname(page_uri), target))
        if not full.startswith("../"):
            return m.group(0)
        return m.group(1) + f"{repo}/blob/main/{full[3:]}" + m.group(3)

    return LINK.sub(fix, text)


def expand_includes(markdown: str, page_uri: str) -> str:
    def inc(m):
        src, heading = m.group(1), m.group(2)
        text = (DOCS / src).read_text()
        if heading:
            try:
                text = section(text, heading)
            except KeyError:
                raise RuntimeError(f"{page_uri}: no section '{heading}' in {src}") from None
        return rebase_links(text, src, page_uri)

    return INCLUDE.sub(inc, markdown)


GALLERY = re.compile(r"^<!-- gallery (\S+) -->\s*$", re.M)


def gallery(pattern: str, page_uri: str, table: str = "REPRODUCTIONS.md") -> str:
    """A figure per file of docs/``pattern``, each captioned by the heading of the
    section of ``table`` that shows it and linked to that section."""
    from markdown.extensions.toc import slugify

    figs = sorted(DOCS.glob(pattern))
    if not figs:
        raise RuntimeError(f"{page_uri}: no figure matches {pattern}")
    lines, out, heading = (DOCS / table).read_text().splitlines(), [], None
    where = {}
    for ln in lines:
        m = re.match(r"#+ (.*)", ln)
        if m:
            heading = m.group(1).strip()
        for f in figs:
            if f.name in ln and f.name not in where:
                where[f.name] = heading
    for f in figs:
        rel = posixpath.relpath(f.relative_to(DOCS).as_posix(), posixpath.dirname(page_uri) or ".")
        h = where.get(f.name)
        link = f"[{h}]({table}#{slugify(h, '-')})" if h else f"not yet shown in [{table}]({table})"
        out += [f"## {f.stem}", "", f"![{f.stem}]({rel})", "", f"Section: {link}.", ""]
    return "\n".join(out)


# ============================================================== the MkDocs events
def on_files(files, config):
    from mkdocs.structure.files import File

    if sys.path[0] != str(ROOT):  # the packages of this checkout, not an installed copy
        sys.path.insert(0, str(ROOT))
    if os.environ.get("GRAN_DOCS_TUTORIALS", "run") == "skip":
        log.warning("GRAN_DOCS_TUTORIALS=skip: the tutorials are not run")
    else:
        _run_tutorials(config)
    for name, r in _RESULTS.items():
        files.append(
            File.generated(config, f"tutorials/{name}.md", content=tutorial_markdown(name, r))
        )
        for fig, data in r["figure_bytes"].items():
            files.append(File.generated(config, f"tutorials/{name}/{fig}", content=data))
    for pkg in PACKAGES:
        files.append(File.generated(config, f"api/{pkg}.md", content=api_markdown(pkg)))
    return files


def on_page_markdown(markdown, page, config, files):
    markdown = expand_includes(markdown, page.file.src_uri)
    markdown = GALLERY.sub(lambda m: gallery(m.group(1), page.file.src_uri), markdown)
    repo = (config.get("repo_url") or "").rstrip("/")
    return outside_links(markdown, page.file.src_uri, repo)


def on_post_page(output, page, config):
    _check_api_page(page, output)
    return output


if __name__ == "__main__":  # the runner: python docs/hooks.py SCRIPT WORKDIR RESULT.json
    script, workdir, result = (Path(a).resolve() for a in sys.argv[1:4])
    sys.path.insert(0, str(ROOT))
    Path(result).write_text(json.dumps(run_cells(script, workdir)))
