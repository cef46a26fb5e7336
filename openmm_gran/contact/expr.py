"""The small expression language in which contact sub-models write their formulas once.

A sub-model formula is a Python expression over scalar names (``h``, ``kn``, ``zeta`` ...)
using ``+ - * / **``, unary minus, numbers and the functions

* ``sqrt(x)``, ``abs(x)``, ``max(a, b)``, ``min(a, b)``;
* ``step(x)``: 1 if x >= 0 else 0 (Lepton's ``step``);
* ``select(c, a, b)``: a if c != 0 else b (Lepton's ``select``).

Each formula is translated, from its syntax tree, into the three forms the project runs:

* ``lepton``: OpenMM's expression syntax (``^`` for powers), for the custom forces;
* ``scalar``: plain Python on floats, pasted into the generated Numba kernel;
* ``numpy``: vectorised NumPy (``np.where`` for ``select``/``step``), for stresses, energies,
  probes and the NumPy contact update.

Names may be renamed on the way (``rename``), so that a sub-model formula can be bound to
whatever variable holds a quantity in each backend.
"""

from __future__ import annotations

import ast
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the annotations only: numpy is imported where a function is made
    import numpy as np

FUNCTIONS = {"sqrt": 1, "abs": 1, "max": 2, "min": 2, "step": 1, "select": 3}
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}


class ExpressionError(ValueError):
    """A sub-model formula uses something outside the expression language."""


def names(expr: str) -> set[str]:
    """Free variable names of ``expr`` (functions excluded)."""
    tree = _parse(expr)
    return {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and n.id not in FUNCTIONS}


def translate(expr: str, target: str, rename: dict | None = None) -> str:
    """``expr`` in the ``target`` form ("lepton", "scalar" or "numpy"), fully parenthesised.
    ``rename`` maps names of the formula to names (or expressions) of the target code."""
    if target not in ("lepton", "scalar", "numpy"):
        raise ValueError(f"unknown target {target!r}")
    return _emit(_parse(expr).body, target, rename or {})


def _parse(expr: str) -> ast.Expression:
    try:
        return ast.parse(expr.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"cannot parse formula {expr!r}: {exc.msg}") from None


def _emit(node, t: str, ren: dict) -> str:
    e = lambda n: _emit(n, t, ren)  # noqa: E731
    if (
        isinstance(node, ast.Constant)
        and isinstance(node.value, (int, float))
        and not isinstance(node.value, bool)
    ):
        return repr(float(node.value))
    if isinstance(node, ast.Name):
        if node.id in FUNCTIONS:
            raise ExpressionError(f"function {node.id} used as a variable")
        v = ren.get(node.id, node.id)
        return f"({v})" if not str(v).isidentifier() else str(v)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        return f"({'-' if isinstance(node.op, ast.USub) else '+'}{e(node.operand)})"
    if isinstance(node, ast.BinOp):
        if isinstance(node.op, ast.Pow):
            op = "^" if t == "lepton" else "**"
            return f"({e(node.left)}{op}{e(node.right)})"
        if type(node.op) in _BINOPS:
            return f"({e(node.left)}{_BINOPS[type(node.op)]}{e(node.right)})"
    if (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id in FUNCTIONS
        and not node.keywords
    ):
        f, args = node.func.id, [e(a) for a in node.args]
        if len(args) != FUNCTIONS[f]:
            raise ExpressionError(f"{f} takes {FUNCTIONS[f]} arguments, got {len(args)}")
        return _call(f, args, t)
    raise ExpressionError(f"unsupported syntax in formula: {ast.dump(node)[:80]}")


def _call(f: str, a: list[str], t: str) -> str:
    if t == "lepton":
        return f"{f}({','.join(a)})"
    if t == "scalar":
        if f == "sqrt":
            return f"math.sqrt({a[0]})"
        if f == "step":
            return f"(1.0 if {a[0]} >= 0.0 else 0.0)"
        if f == "select":
            return f"({a[1]} if {a[0]} != 0.0 else {a[2]})"
        return f"{f}({','.join(a)})"
    # numpy
    if f == "step":
        return f"np.where({a[0]} >= 0.0, 1.0, 0.0)"
    if f == "select":
        return f"np.where({a[0]} != 0.0, {a[1]}, {a[2]})"
    np_name = {"sqrt": "np.sqrt", "abs": "np.abs", "max": "np.maximum", "min": "np.minimum"}[f]
    return f"{np_name}({','.join(a)})"


def numpy_function(expr: str, args: tuple[str, ...]) -> Callable[..., np.ndarray]:
    """A vectorised NumPy function of ``args`` evaluating ``expr`` (invalid values of the
    branches that ``select`` discards are silenced)."""
    import numpy as np

    src = translate(expr, "numpy")
    code = compile(src, f"<formula {expr}>", "eval")

    def f(*values):
        env = dict(zip(args, (np.asarray(v, float) for v in values)))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return np.asarray(eval(code, {"np": np}, env), float)  # noqa: S307 - own formulas

    f.__doc__ = f"{expr}  (arguments: {', '.join(args)})"
    return f
