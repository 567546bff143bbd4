"""planner.network.scip: the callback's rows reach SCIP exactly as MathOpt would write them."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from ortools.math_opt.python import mathopt

from planner.network.scip import _Rows


def _official(x: list, plus: list[int], minus: list[int], lb: float, ub: float, lazy: bool):
    """The same row through MathOpt's own expression path."""
    result = mathopt.CallbackResult()
    expr = mathopt.fast_sum([x[i] for i in plus]) - mathopt.fast_sum([x[i] for i in minus])
    result.add_generated_constraint(expr=expr, lb=lb, ub=ub, is_lazy=lazy)
    return result.to_proto()


@settings(max_examples=60, deadline=None)
@given(
    data=st.data(),
    n=st.integers(1, 12),
    bounds=st.sampled_from([(1.0, math.inf), (-math.inf, 0.0), (-math.inf, 1.0)]),
    lazy=st.booleans(),
)
def test_rows_give_the_proto_mathopt_writes(data, n: int, bounds, lazy: bool) -> None:
    model = mathopt.Model()
    model.add_binary_variable(name="other")  # ids need not start at 0
    x = [model.add_binary_variable(name=f"x{i}") for i in range(n)]
    ids = np.array([v.id for v in x], np.int64)
    idx = st.lists(st.integers(0, n - 1), max_size=8)
    plus, minus = data.draw(idx), data.draw(idx)  # repeats and overlaps: terms add up
    fast = _Rows()
    fast.add_row(ids, np.array(plus, np.int64), np.array(minus, np.int64), bounds, lazy=lazy)
    got = fast.to_proto()
    want = _official(x, plus, minus, *bounds, lazy)
    assert len(got.cuts) == len(want.cuts) == 1
    g, w = got.cuts[0], want.cuts[0]
    assert (g.is_lazy, g.lower_bound, g.upper_bound) == (w.is_lazy, w.lower_bound, w.upper_bound)
    assert list(g.linear_expression.ids) == sorted(g.linear_expression.ids)  # as protos need
    official = {
        i: v for i, v in zip(w.linear_expression.ids, w.linear_expression.values) if v != 0
    }  # MathOpt keeps the zero term of x - x; the fast path drops it
    assert dict(zip(g.linear_expression.ids, g.linear_expression.values)) == official


def test_rows_keep_the_other_fields_of_the_result() -> None:
    model = mathopt.Model()
    x = [model.add_binary_variable() for _ in range(3)]
    rows = _Rows()
    rows.terminate = True
    rows.add_lazy_constraint(x[0] + x[1] >= 1)  # the official path still works beside
    rows.add_row(
        np.array([v.id for v in x]), np.array([2]), np.array([0, 1]), (-math.inf, 0.0), lazy=False
    )
    proto = rows.to_proto()
    assert proto.terminate
    assert [list(c.linear_expression.ids) for c in proto.cuts] == [[0, 1], [0, 1, 2]]
    assert [list(c.linear_expression.values) for c in proto.cuts] == [[1, 1], [-1, -1, 1]]
    assert [c.is_lazy for c in proto.cuts] == [True, False]
