"""Every public function and method of openmm_gran, probes and protocols has type hints on
its parameters and its return (issue 25): the API reference shows the signatures with them.

Public: a function, or a method of a class, without a leading underscore, at the top level of
a module whose dotted name has no part with a leading underscore (the modules of the API
reference, docs/hooks.py); ``__init__`` counts for its parameters (the signature of its class
in the reference), ``self``/``cls`` and a staticmethod's first parameter aside. The check
reads the source with ast (nothing is imported), in well under a second."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("openmm_gran", "probes", "protocols")

# Parameters that cannot be annotated, {module: parameter names}: none. A type whose module
# imports this one (directly or not) is imported under ``if TYPE_CHECKING:``, which
# tests/test_layout.py does not count as an import (it never runs), so the annotation closes
# no import circle (issue 25).
BLOCKED: dict[str, set[str]] = {}

# Functions of modules being changed on other branches: annotated there (remove on merge).
PENDING = {}


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _missing(fn: ast.FunctionDef | ast.AsyncFunctionDef, method: bool) -> list[str]:
    """The parameters of ``fn`` without an annotation, and "return" when it has none."""
    a = fn.args
    params = a.posonlyargs + a.args
    static = any(isinstance(d, ast.Name) and d.id == "staticmethod" for d in fn.decorator_list)
    if method and params and not static:
        params = params[1:]  # self / cls
    out = [p.arg for p in params + a.kwonlyargs if p.annotation is None]
    out += [f"*{v.arg}" for v in (a.vararg,) if v is not None and v.annotation is None]
    out += [f"**{v.arg}" for v in (a.kwarg,) if v is not None and v.annotation is None]
    if fn.returns is None and fn.name != "__init__":
        out.append("return")
    return out


@functools.cache  # the two tests read the tree once
def unannotated(root: Path = ROOT, packages: tuple = PACKAGES) -> dict[str, tuple[str, list]]:
    """{qualified name: (module, what lacks a hint)} of the public functions and methods."""
    funcs = (ast.FunctionDef, ast.AsyncFunctionDef)
    found = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            mod = _module_name(path, root)
            if any(part.startswith("_") for part in mod.split(".")):
                continue
            for node in ast.parse(path.read_text(encoding="utf-8")).body:
                if not isinstance(node, (*funcs, ast.ClassDef)) or node.name.startswith("_"):
                    continue
                if isinstance(node, funcs):
                    members = [(node.name, node, False)]
                else:
                    members = [
                        (f"{node.name}.{m.name}", m, True)
                        for m in node.body
                        if isinstance(m, funcs)
                        and (not m.name.startswith("_") or m.name == "__init__")
                    ]
                for name, fn, method in members:
                    missing = _missing(fn, method)
                    if missing:
                        found[f"{mod}.{name}"] = (mod, missing)
    return found


def _not_allowed(found: dict) -> dict:
    out = {}
    for name, (mod, missing) in found.items():
        if name in PENDING:
            continue
        left = [m for m in missing if m.lstrip("*") not in BLOCKED.get(mod, ())]
        if left:
            out[name] = left
    return out


def test_public_functions_have_type_hints():
    bad = _not_allowed(unannotated())
    listing = "\n".join(f"  {name}: {', '.join(m)}" for name, m in sorted(bad.items()))
    assert not bad, f"public functions without type hints (parameters or return):\n{listing}"


def test_allow_lists_shrink():
    """Every allow-list entry is still needed: an annotated one leaves the list."""
    found = unannotated()
    used = {(mod, m.lstrip("*")) for mod, missing in found.values() for m in missing}
    stale = [
        f"{mod}: {p}" for mod, ps in BLOCKED.items() for p in sorted(ps) if (mod, p) not in used
    ]
    stale += sorted(name for name in PENDING if name not in found)
    assert stale == [], f"annotated now, remove from BLOCKED/PENDING: {stale}"


def test_the_check_sees_methods_and_skips_private_names(tmp_path):
    """The walker itself: public functions and methods (``__init__`` without a return),
    nothing private, nothing in a private module."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("def f(x): pass\n")
    (pkg / "_private.py").write_text("def g(x): pass\n")
    (pkg / "m.py").write_text(
        "def ok(x: int) -> int: return x\n"
        "def _hidden(x): pass\n"
        "class A:\n"
        "    def __init__(self, a, b: int): pass\n"
        "    def m(self, y: int): pass\n"
        "    @staticmethod\n"
        "    def s(z) -> None: pass\n"
        "    def _p(self, q): pass\n"
        "    def v(self, *args, **kw: int) -> None: pass\n"
        "class _B:\n"
        "    def m(self, y): pass\n"
    )
    got = {k: v[1] for k, v in unannotated(tmp_path, ("pkg",)).items()}
    assert got == {
        "pkg.f": ["x", "return"],
        "pkg.m.A.__init__": ["a"],
        "pkg.m.A.m": ["return"],
        "pkg.m.A.s": ["z"],
        "pkg.m.A.v": ["*args"],
    }
