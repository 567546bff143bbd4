"""The MILP models of :mod:`planner.network.milp` as MathOpt models (formulation there).

Models are accumulated as numpy arrays (:class:`LpBuilder`) and turned into a MathOpt model
through its proto (about 4x faster than through Python expressions). Both builders are pure
functions of a :class:`~planner.network.presolve.Presolved` problem, an upper bound ``ub`` for
(4) and a warm start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from ortools.math_opt import model_pb2
from ortools.math_opt.python import mathopt
from scipy.sparse.csgraph import breadth_first_order

from planner.network.presolve import Presolved

#: Cover rows (2) in the initial model: this many (or a tenth of the pieces if more).
INITIAL_PIECES = 300
#: Largest flow model that gets a complete warm start (every arc); larger ones a partial one.
MAX_FULL_HINT = 200_000


class LpBuilder:
    """Accumulates a MILP as numpy arrays and turns it into a MathOpt model via its proto.

    (Building through the proto is about 4x faster than through Python expressions.)
    """

    def __init__(self) -> None:
        self.var_lb: list[NDArray[np.float64]] = []
        self.var_ub: list[NDArray[np.float64]] = []
        self.var_int: list[NDArray[np.bool_]] = []
        self.obj: list[NDArray[np.float64]] = []
        self.row_lb: list[NDArray[np.float64]] = []
        self.row_ub: list[NDArray[np.float64]] = []
        self.entries: list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]] = []
        self.n_vars = 0
        self.n_rows = 0

    def add_vars(self, count: int, *, lb, ub, integer: bool, obj: float = 0.0):
        ids = np.arange(self.n_vars, self.n_vars + count, dtype=np.int64)
        self.var_lb.append(np.broadcast_to(np.asarray(lb, float), (count,)).copy())
        self.var_ub.append(np.broadcast_to(np.asarray(ub, float), (count,)).copy())
        self.var_int.append(np.full(count, integer))
        self.obj.append(np.full(count, float(obj)))
        self.n_vars += count
        return ids

    def add_rows(self, row, col, coef, *, n_rows: int, lb, ub) -> NDArray[np.int64]:
        """Rows ``lb <= Σ coef·x[col] <= ub``; ``row`` is local (0..n_rows-1)."""
        ids = np.arange(self.n_rows, self.n_rows + n_rows, dtype=np.int64)
        self.row_lb.append(np.broadcast_to(np.asarray(lb, float), (n_rows,)).copy())
        self.row_ub.append(np.broadcast_to(np.asarray(ub, float), (n_rows,)).copy())
        self.entries.append(
            (
                np.asarray(row, np.int64) + self.n_rows,
                np.asarray(col, np.int64),
                np.broadcast_to(np.asarray(coef, float), (len(row),)).copy(),
            )
        )
        self.n_rows += n_rows
        return ids

    def build(self) -> mathopt.Model:
        proto = model_pb2.ModelProto(name="standpoint_network")
        ids = list(range(self.n_vars))
        proto.variables.ids.extend(ids)
        proto.variables.lower_bounds.extend(np.concatenate(self.var_lb).tolist())
        proto.variables.upper_bounds.extend(np.concatenate(self.var_ub).tolist())
        proto.variables.integers.extend(np.concatenate(self.var_int).tolist())
        obj = np.concatenate(self.obj)
        nz = np.flatnonzero(obj)
        proto.objective.maximize = False
        proto.objective.linear_coefficients.ids.extend(nz.tolist())
        proto.objective.linear_coefficients.values.extend(obj[nz].tolist())
        proto.linear_constraints.ids.extend(range(self.n_rows))
        proto.linear_constraints.lower_bounds.extend(np.concatenate(self.row_lb).tolist())
        proto.linear_constraints.upper_bounds.extend(np.concatenate(self.row_ub).tolist())
        row = np.concatenate([e[0] for e in self.entries])
        col = np.concatenate([e[1] for e in self.entries])
        val = np.concatenate([e[2] for e in self.entries])
        mat = sp.coo_matrix((val, (row, col)), shape=(self.n_rows, self.n_vars)).tocsr()
        mat.sum_duplicates()
        mat.eliminate_zeros()
        coo = mat.tocoo()  # canonical CSR -> row-major, column-sorted
        proto.linear_constraint_matrix.row_ids.extend(coo.row.tolist())
        proto.linear_constraint_matrix.column_ids.extend(coo.col.tolist())
        proto.linear_constraint_matrix.coefficients.extend(coo.data.tolist())
        return mathopt.Model.from_model_proto(proto)


@dataclass(slots=True)
class BuiltModel:
    model: mathopt.Model
    x: list  # MathOpt variables of x, in presolved-candidate order
    hint: dict
    n_vars: int
    n_cons: int


def initial_pieces(pre: Presolved) -> NDArray[np.int64]:
    """Pieces whose cover rows (2) start in the model: the rarest ones (fewest scanners).

    The other rows of (2) are added lazily when violated (geometric covers need only a small
    fraction of them), which keeps the LP small.
    """
    q = pre.cover.shape[1]
    k = min(q, max(INITIAL_PIECES, q // 10))
    sizes = np.diff(pre.cover.tocsc().indptr)
    return np.sort(np.argsort(sizes, kind="stable")[:k]).astype(np.int64)


def _base_rows(
    lp: LpBuilder, pre: Presolved, x: NDArray[np.int64], ub: int, pieces: NDArray[np.int64]
) -> None:
    """The initial rows of (2) (``pieces``), (4) and, when ``pre.excess`` is set, (12)."""
    m = pre.n_candidates
    csc = pre.cover.tocsc()[:, pieces]
    q = csc.shape[1]
    piece = np.repeat(np.arange(q), np.diff(csc.indptr))
    lp.add_rows(piece, x[csc.indices], 1.0, n_rows=q, lb=1.0, ub=math.inf)  # (2)
    lp.add_rows(np.zeros(m, np.int64), x, 1.0, n_rows=1, lb=-math.inf, ub=float(ub))  # (4)
    if pre.excess is not None:  # (12) Σ (s_i − L') x_i >= W − L'
        ex = pre.excess
        lp.add_rows(np.zeros(m, np.int64), x, ex.coef_m, n_rows=1, lb=ex.rhs_m, ub=math.inf)


def _x_vars(lp: LpBuilder, pre: Presolved) -> NDArray[np.int64]:
    """Binary x (objective 1); forced candidates get lower bound 1, constraint (3)."""
    return lp.add_vars(
        pre.n_candidates, lb=pre.forced.astype(float), ub=1.0, integer=True, obj=1.0
    )  # (1), (3)


def _flow_hint(
    pre: Presolved, chosen: NDArray[np.int64], root: int
) -> dict[tuple[int, int], float]:
    """Arc flows of a spanning arborescence of ``G[chosen]`` rooted at ``root`` (subtree sizes)."""
    sub = pre.graph()[chosen][:, chosen]
    pos = int(np.flatnonzero(chosen == root)[0])
    order, pred = breadth_first_order(sub, pos, directed=False, return_predecessors=True)
    size = np.ones(len(chosen))
    flows: dict[tuple[int, int], float] = {}
    for v in order[::-1]:
        p = pred[v]
        if p >= 0:
            size[p] += size[v]
            flows[(int(chosen[p]), int(chosen[v]))] = float(size[v])
    return flows


def build_flow_model(pre: Presolved, ub: int, hint: NDArray[np.int64]) -> BuiltModel:
    lp = LpBuilder()
    m = pre.n_candidates
    x = _x_vars(lp, pre)
    _base_rows(lp, pre, x, ub, initial_pieces(pre))
    big_m = float(ub)
    roots, fixed = _root_set(pre)
    fixed_root = int(roots[0]) if fixed else -1
    # y: root choice (6); y_of[p] = variable id or -1.
    y_of = np.full(m, -1, np.int64)
    if fixed_root < 0:
        y_of[roots] = _add_root_rows(lp, x, roots)
    coo = sp.triu(pre.graph(), k=1).tocoo()
    tail = np.concatenate([coo.row, coo.col]).astype(np.int64)
    head = np.concatenate([coo.col, coo.row]).astype(np.int64)
    if fixed_root >= 0:
        keep = head != fixed_root  # no flow into a fixed root
        tail, head = tail[keep], head[keep]
    f = lp.add_vars(len(tail), lb=0.0, ub=big_m - 1.0, integer=False)
    # (7): Σ_in f − Σ_out f − x_p + M·y_p >= 0   (root p = fixed_root: y_p = 1 -> rhs 1 − M)
    rows7 = np.concatenate([head, tail, np.arange(m)])
    cols7 = np.concatenate([f, f, x])
    coef7 = np.concatenate([np.ones(len(f)), -np.ones(len(f)), -np.ones(m)])
    lb7 = np.zeros(m)
    if fixed_root >= 0:
        lb7[fixed_root] = -big_m
    else:
        rows7 = np.concatenate([rows7, roots])
        cols7 = np.concatenate([cols7, y_of[roots]])
        coef7 = np.concatenate([coef7, np.full(len(roots), big_m)])
    lp.add_rows(rows7, cols7, coef7, n_rows=m, lb=lb7, ub=math.inf)
    # (8): Σ_in f − (M − 1)·x_p + (M − 1)·y_p <= 0
    rows8 = np.concatenate([head, np.arange(m)])
    cols8 = np.concatenate([f, x])
    coef8 = np.concatenate([np.ones(len(f)), np.full(m, -(big_m - 1.0))])
    if fixed_root < 0:
        rows8 = np.concatenate([rows8, roots])
        cols8 = np.concatenate([cols8, y_of[roots]])
        coef8 = np.concatenate([coef8, np.full(len(roots), big_m - 1.0)])
    lp.add_rows(rows8, cols8, coef8, n_rows=m, lb=-math.inf, ub=0.0)
    model = lp.build()
    xv = [model.get_variable(int(i)) for i in x]
    values: dict = {}
    if len(hint):
        val = np.zeros(lp.n_vars)
        val[x[hint]] = 1.0
        in_hint = np.zeros(m, bool)
        in_hint[hint] = True
        root = fixed_root if fixed_root >= 0 else int(roots[in_hint[roots]][0])
        if fixed_root < 0:
            val[y_of[root]] = 1.0
        flows = _flow_hint(pre, hint, root)
        if flows:
            keys = tail * m + head
            order = np.argsort(keys)
            want = np.array([a * m + b for a, b in flows], np.int64)
            val[f[order[np.searchsorted(keys[order], want)]]] = list(flows.values())
        # A complete hint (flows included) unless the graph is huge; SCIP completes a partial
        # one (x, y and the flows of the arborescence) itself.
        ids = np.arange(lp.n_vars) if lp.n_vars <= MAX_FULL_HINT else np.flatnonzero(val)
        if lp.n_vars > MAX_FULL_HINT:
            ids = np.union1d(ids, np.concatenate([x, y_of[y_of >= 0]]))
        values = {model.get_variable(int(i)): float(val[i]) for i in ids}
    return BuiltModel(model, xv, values, lp.n_vars, lp.n_rows)


def _root_set(pre: Presolved) -> tuple[NDArray[np.int64], bool]:
    """``R0`` of (6): one forced candidate (fixed root) or the scanners of the rarest piece."""
    if pre.forced.any():
        return np.array([int(np.flatnonzero(pre.forced)[0])]), True
    csc = pre.cover.tocsc()
    t = int(np.argmin(np.diff(csc.indptr)))
    return csc.indices[csc.indptr[t] : csc.indptr[t + 1]].astype(np.int64), False


def _add_root_rows(
    lp: LpBuilder, x: NDArray[np.int64], roots: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Root variables ``y`` with (6): ``y_p <= x_p`` and ``Σ y = 1``."""
    k = len(roots)
    y = lp.add_vars(k, lb=0.0, ub=1.0, integer=True)
    lp.add_rows(
        np.repeat(np.arange(k), 2),
        np.stack([y, x[roots]], 1).ravel(),
        np.tile([1.0, -1.0], k),
        n_rows=k,
        lb=-math.inf,
        ub=0.0,
    )  # (6) y_p <= x_p
    lp.add_rows(np.zeros(k, np.int64), y, 1.0, n_rows=1, lb=1.0, ub=1.0)  # (6) Σ y = 1
    return y


def build_cuts_model(pre: Presolved, ub: int, hint: NDArray[np.int64]) -> BuiltModel:
    lp = LpBuilder()
    x = _x_vars(lp, pre)
    _base_rows(lp, pre, x, ub, initial_pieces(pre))
    model = lp.build()
    xv = [model.get_variable(int(i)) for i in x]
    values: dict = {}
    if len(hint):
        chosen = np.zeros(len(xv))
        chosen[hint] = 1.0
        values = {v: float(c) for v, c in zip(xv, chosen, strict=True)}
    return BuiltModel(model, xv, values, lp.n_vars, lp.n_rows)
