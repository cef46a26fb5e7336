"""The layout of the packages: no module imports another in a circle (module-level and
deferred imports alike; an import under ``if TYPE_CHECKING:`` never runs and does not
count), the run loop is the one place that advances time, and the one place that builds a
progress bar is openmm_gran.reporters.progress."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("openmm_gran", "probes", "protocols")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict:
    return {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def _is_type_checking(test: ast.expr) -> bool:
    """``TYPE_CHECKING`` or ``typing.TYPE_CHECKING``: the test of a block that never runs."""
    if isinstance(test, ast.Name):
        return test.id == "TYPE_CHECKING"
    return (
        isinstance(test, ast.Attribute)
        and test.attr == "TYPE_CHECKING"
        and isinstance(test.value, ast.Name)
        and test.value.id == "typing"
    )


def _run_time_nodes(tree: ast.AST):
    """Every node of ``tree`` as ast.walk gives them, less the bodies of the
    ``if TYPE_CHECKING:`` blocks (their ``else`` runs, and is kept)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.extend([node.test, *node.orelse])
        else:
            todo.extend(ast.iter_child_nodes(node))


def _imports(name: str, path: Path, known: set) -> set:
    """The project modules that ``name`` imports anywhere in its file at run time (an
    import under ``if TYPE_CHECKING:`` is for the type checker only)."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    out = set()
    for node in _run_time_nodes(ast.parse(path.read_text())):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[: len(base) - node.level + 1]
                mod = ".".join(stem + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import mod` imports the module; `from pkg import name`, the package
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def import_cycles() -> list:
    """Strongly connected components of more than one module (Tarjan)."""
    mods = _modules()
    graph = {m: _imports(m, p, set(mods)) for m, p in mods.items()}
    index, low, stack, on, comps, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for m in graph:
        if m not in index:
            visit(m)
    return comps


def test_no_import_circle():
    assert import_cycles() == []


def test_the_cycle_finder_finds_a_circle(tmp_path, monkeypatch):
    """The check itself: two modules importing each other are reported."""
    pkg = tmp_path / "openmm_gran"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import x\n")
    (pkg / "b.py").write_text("def f():\n    from .a import y\n")
    for other in ("probes", "protocols"):
        (tmp_path / other).mkdir()
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    assert import_cycles() == [["openmm_gran.a", "openmm_gran.b"]]


def test_imports_under_type_checking_close_no_circle(tmp_path, monkeypatch):
    """The check itself: an import that only the type checker sees (``if TYPE_CHECKING:``
    or ``if typing.TYPE_CHECKING:``, at module level or in a function) closes no circle;
    the same import at run time, or in the ``else`` of such a block, does."""
    pkg = tmp_path / "openmm_gran"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import x\n")
    for other in ("probes", "protocols"):
        (tmp_path / other).mkdir()
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    b = pkg / "b.py"
    for only_typing in (
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import y\n",
        "import typing\nif typing.TYPE_CHECKING:\n    from .a import y\n",
        "def f():\n    from typing import TYPE_CHECKING\n"
        "    if TYPE_CHECKING:\n        import openmm_gran.a\n",
    ):
        b.write_text(only_typing)
        assert import_cycles() == [], only_typing
    for run_time in (
        "from .a import y\n",
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    pass\n"
        "else:\n    from .a import y\n",
        "import sys\nif sys.version_info >= (3,):\n    from .a import y\n",
    ):
        b.write_text(run_time)
        assert import_cycles() == [["openmm_gran.a", "openmm_gran.b"]], run_time


def test_one_place_builds_a_progress_bar():
    users = [p for m, p in _modules().items() if "tqdm" in p.read_text()]
    assert [u.relative_to(ROOT).as_posix() for u in users] == ["openmm_gran/reporters/progress.py"]


# ------------------------------------------------------------------ function lengths
#: the functions over 80 lines still allowed, each owned by another piece of work; the list
#: only shrinks (an entry that is no longer long fails test_long_function_allow_list_shrinks)
LONG_ALLOWED: tuple = ()


def _long_functions():
    import sys

    sys.path.insert(0, str(ROOT / "bench"))
    try:
        from function_lengths import LIMIT, long_functions
    finally:
        sys.path.remove(str(ROOT / "bench"))
    return LIMIT, [f"{rel}::{name}" for rel, name, _, _ in long_functions(root=ROOT)]


def test_no_long_functions():
    """No function over 80 lines (bench/function_lengths.py) outside the allow-list."""
    from fnmatch import fnmatchcase

    limit, found = _long_functions()
    over = [f for f in found if not any(fnmatchcase(f, a) for a in LONG_ALLOWED)]
    assert limit == 80
    assert over == [], f"functions over {limit} lines: {over}"


def test_long_function_allow_list_shrinks():
    """Every allow-list entry still names a long function: a split one leaves the list."""
    from fnmatch import fnmatchcase

    _, found = _long_functions()
    stale = [a for a in LONG_ALLOWED if not any(fnmatchcase(f, a) for f in found)]
    assert stale == [], f"no longer over 80 lines, remove from LONG_ALLOWED: {stale}"


def test_function_lengths_counts_nested_and_methods(tmp_path):
    """The counter sees methods and nested functions, with their whole span."""
    import sys

    sys.path.insert(0, str(ROOT / "bench"))
    try:
        from function_lengths import function_lengths, long_functions
    finally:
        sys.path.remove(str(ROOT / "bench"))
    body = "\n".join(f"        x{i} = {i}" for i in range(85))
    (tmp_path / "pkg").mkdir()
    f = tmp_path / "pkg" / "m.py"
    f.write_text(
        f"class A:\n    def long(self):\n{body}\n        return 0\n\n"
        "def short():\n    def inner():\n        return 1\n    return inner\n"
    )
    got = {name: n for _, name, _, n in function_lengths(f, tmp_path)}
    assert got == {"A.long": 87, "short": 4, "short.inner": 2}
    assert [g[1] for g in long_functions(("pkg",), 80, tmp_path)] == ["A.long"]


def test_the_module_paths_of_0_1_give_the_same_modules(tmp_path):
    """The layout in subpackages kept the module paths of 0.1 importable (openmm_gran._moved):
    an old path is the new module itself (one class, one monkeypatch), with a
    DeprecationWarning naming the new path; an old module that became a package forwards
    its names; ``python -m`` of an old path runs the new module."""
    import importlib
    import subprocess
    import sys
    import warnings

    from openmm_gran._moved import MOVED, MOVED_PACKAGES, new_path

    pairs = [
        ("openmm_gran.io", "openmm_gran.files.state_file"),
        ("openmm_gran.models.normal", "openmm_gran.contact.normal"),
        ("openmm_gran.models.contact_law", "openmm_gran.contact.law"),
        ("openmm_gran.backends.base", "openmm_gran.engine.backends.base"),
        ("protocols.study_tasks", "protocols.studies.tasks"),
    ]
    for old, new in pairs:
        assert new_path(old) == new
        sys.modules.pop(old, None)
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            mod = importlib.import_module(old)
        assert mod is importlib.import_module(new), old
        assert mod.__name__ == new and mod.__spec__.name == new  # the real module untouched
        assert any(
            issubclass(x.category, DeprecationWarning) and new in str(x.message) for x in w
        ), old
    # every entry of the table points at a module that exists, and no old path does
    for old, new in list(MOVED.items()) + list(MOVED_PACKAGES.items()):
        assert importlib.util.find_spec(new) is not None, new
        if not new.startswith(old + "."):
            assert not (ROOT / (old.replace(".", "/") + ".py")).exists(), old
    from openmm_gran.engine import Simulation
    from openmm_gran.engine.simulation import Simulation as S2
    from openmm_gran.state import State
    from openmm_gran.state.state import State as T2

    assert Simulation is S2 and State is T2
    r = subprocess.run(
        [sys.executable, "-m", "openmm_gran.fabric", "--help"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    )
    assert r.returncode == 0 and "usage" in r.stdout.lower(), r.stderr[-2000:]


def test_old_entry_point_of_gran_still_gives_the_function():
    """`from openmm_gran.cli import main` (the console script of an install made before the
    layout, entry point openmm_gran.cli:main) must give the function, not a submodule: no
    module of openmm_gran.cli may be named like a name the old module exported."""
    import importlib
    import subprocess
    import sys

    code = "from openmm_gran.cli import main; import sys; sys.exit(0 if callable(main) else 3)"
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    )
    assert r.returncode == 0, r.stderr[-2000:]
    gran = importlib.import_module("openmm_gran.cli.gran")
    subs = {p.stem for p in (ROOT / "openmm_gran" / "cli").glob("*.py")}
    assert not subs & {n for n in dir(gran) if not n.startswith("_")}, subs
