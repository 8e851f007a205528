"""``--only EXPR``: pick runs by their axes.

The language, by example::

    variant=flexmatch                 one axis, one value
    variant=flexmatch|freematch       any of several values
    variant=flexmatch,topk=full       comma: every clause must hold
    tau_lb>=0.7,soft=yes              numeric comparisons: < <= > >=
    variant!=on                       not equal (to any of the values)
    variant=on; topk=full,seed=0      semicolon: either group may hold

Axes: variant, tau, tau_lb, soft, contextual, topk, train_size, seed. Booleans are
yes/no (or true/false), ``topk`` is an integer or ``full``, ``tau_lb`` may be ``none``.
"""

from __future__ import annotations

import difflib
import re
from typing import Any, Callable

from sslbench.errors import UserError
from sslbench.runner.recipe import AXES

_CLAUSE = re.compile(r"^\s*([A-Za-z_]+)\s*(!=|<=|>=|=|<|>)\s*(.+?)\s*$")
_TRUE, _FALSE = {"yes", "y", "true", "1"}, {"no", "n", "false", "0"}


def _value(axis: str, text: str, expr: str) -> Any:
    t = text.strip().lower()
    try:
        if axis == "variant":
            if t not in ("on", "fixmatch", "flexmatch", "freematch"):
                raise ValueError
            return t
        if axis in ("soft", "contextual"):
            if t in _TRUE or t in _FALSE:
                return t in _TRUE
            raise ValueError
        if axis == "topk":
            return "full" if t == "full" else int(t)
        if axis in ("tau", "tau_lb"):
            return None if t == "none" else float(t)
        return None if t == "none" else int(t)
    except ValueError:
        raise UserError(f"--only {expr!r}: {text!r} is not a value of {axis}") from None


def _numeric(v: Any) -> float | None:
    if v == "full":
        return float("inf")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v)


def parse_only(expr: str | None) -> Callable[[dict[str, Any]], bool]:
    """A predicate over a run's full axes dict; a bad expression is a one-line :class:`UserError`."""
    if expr is None or not expr.strip():
        return lambda axes: True
    groups = []
    for group_text in expr.split(";"):
        clauses = []
        for clause in group_text.split(","):
            m = _CLAUSE.match(clause)
            if not m:
                raise UserError(f"--only {expr!r}: cannot read {clause.strip()!r}; write axis=value (see --help)")
            axis, op, values_text = m.groups()
            if axis not in AXES:
                near = difflib.get_close_matches(axis, AXES, n=1, cutoff=0.5)
                hint = f"; did you mean {near[0]!r}?" if near else f"; axes: {', '.join(AXES)}"
                raise UserError(f"--only {expr!r}: unknown axis {axis!r}{hint}")
            values = [_value(axis, v, expr) for v in values_text.split("|")]
            if op in ("<", "<=", ">", ">=") and (len(values) != 1 or _numeric(values[0]) is None):
                raise UserError(f"--only {expr!r}: {op} needs one number for {axis}")
            clauses.append((axis, op, values))
        groups.append(clauses)

    def holds(axes: dict[str, Any], axis: str, op: str, values: list) -> bool:
        v = axes.get(axis)
        if op == "=":
            return v in values
        if op == "!=":
            return v not in values
        a, b = _numeric(v), _numeric(values[0])
        if a is None:
            return False
        return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b}[op]

    return lambda axes: any(all(holds(axes, *c) for c in group) for group in groups)
