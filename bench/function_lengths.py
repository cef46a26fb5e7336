"""Functions longer than a limit (default 80 lines, decorators excluded, docstring
included) in the project's packages, counted with Python's ast.

    python bench/function_lengths.py [--limit 80] [--json] [DIR ...]

DIR (a folder or a file) defaults to openmm_gran probes protocols bench. Prints one line per
function over the limit, "path:line qualified.name lines", longest first, then the count; --json
prints the list as JSON. tests/test_layout.py::test_no_long_functions holds the allow-list.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DIRS = ("openmm_gran", "probes", "protocols", "bench")
LIMIT = 80


def function_lengths(path: Path, root: Path = ROOT):
    """(relative path, qualified name, first line, lines) of every function of a file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    rel = path.resolve().relative_to(root).as_posix()
    out = []

    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                out.append((rel, name, child.lineno, child.end_lineno - child.lineno + 1))
                walk(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")
            else:
                walk(child, prefix)

    walk(tree, "")
    return out


def long_functions(dirs=DIRS, limit: int = LIMIT, root: Path = ROOT) -> list:
    """The functions of ``dirs`` over ``limit`` lines, longest first."""
    found = []
    for d in dirs:
        top = root / d
        for path in [top] if top.is_file() else sorted(top.rglob("*.py")):
            found += [f for f in function_lengths(path, root) if f[3] > limit]
    return sorted(found, key=lambda f: (-f[3], f[0], f[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python bench/function_lengths.py", description="Functions over a number of lines."
    )
    p.add_argument("dirs", nargs="*", default=list(DIRS), metavar="DIR")
    p.add_argument("--limit", type=int, default=LIMIT, help="lines (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print the list as JSON")
    args = p.parse_args(argv)
    found = long_functions(args.dirs, args.limit)
    if args.json:
        print(
            json.dumps(
                [dict(path=f[0], function=f[1], line=f[2], lines=f[3]) for f in found], indent=1
            )
        )
    else:
        for rel, name, line, n in found:
            print(f"{rel}:{line} {name} {n}")
        print(f"{len(found)} functions over {args.limit} lines")
    return 0


if __name__ == "__main__":
    sys.exit(main())
