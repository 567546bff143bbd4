"""Independent check of a standpoint network, from the problem's own matrices.

Every plan :func:`planner.network.milp.solve_network` returns (and every incumbent it reports
while solving) passes :func:`check_solution`; it never looks at solver variables.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from planner.network.problem import EDGE_TOLERANCE_M, CoverProblem


def _n_groups(problem: CoverProblem, c: NDArray[np.int64]) -> int:
    """Connected components of the overlap graph induced by the rows ``c`` (unique, sorted).

    The same edges as :meth:`CoverProblem.edges` restricted to ``c``, read from the ``c x c``
    block of ``overlap_m`` instead of from all edges (whose COO copy of the upper triangle
    took ~300 MiB per plan checked on Helsinki 300 m, 13 M stored overlaps).
    """
    sub = sp.csr_matrix(problem.overlap_m)[c][:, c]
    upper = sp.triu(sub, k=1).tocoo()
    keep = upper.data >= problem.min_overlap_m - EDGE_TOLERANCE_M
    g = sp.coo_matrix(
        (np.ones(int(keep.sum())), (upper.row[keep], upper.col[keep])), shape=(len(c),) * 2
    )
    return int(connected_components(g, directed=False)[0])


def check_solution(
    problem: CoverProblem, chosen: NDArray[np.int64], *, connectivity: bool = True
) -> list[str]:
    """Re-check a plan on the problem's own matrices (not on any solver's variables).

    Parameters
    ----------
    problem : CoverProblem
    chosen : array_like, shape (k,), int
        Chosen candidate rows.
    connectivity : bool
        Also require the chosen set to be connected in the overlap graph
        (``overlap_m >= min_overlap_m``).

    Returns
    -------
    list of str
        Problems found; empty when the plan is valid.
    """
    errors: list[str] = []
    c = np.asarray(chosen)
    n = problem.n_candidates
    if c.ndim != 1 or (len(c) and not np.issubdtype(c.dtype, np.integer)):
        return [f"chosen must be a 1-D array of row indices, got shape {c.shape} {c.dtype}."]
    c = c.astype(np.int64)
    if len(c) and (c.min() < 0 or c.max() >= n):
        return [f"chosen has rows outside 0..{n - 1}."]
    if len(np.unique(c)) != len(c):
        errors.append("chosen lists a standpoint more than once.")
    c = np.unique(c)
    missing_pins = np.setdiff1d(problem.pinned, c)
    if len(missing_pins):
        errors.append(f"pinned standpoints not chosen: rows {missing_pins.tolist()}.")
    scanned = np.zeros(problem.scan.shape[1], bool)
    if len(c):
        scanned[sp.csr_matrix(problem.scan)[c].indices] = True
    uncovered = problem.targets[~scanned[problem.targets]]
    if len(uncovered):
        length = float(problem.piece_target_length_m[uncovered].sum())
        errors.append(
            f"{len(uncovered)} target pieces ({length:.2f} m) are not scanned, e.g. pieces "
            f"{uncovered[:5].tolist()}."
        )
    if connectivity and len(c) > 1:
        n_comp = _n_groups(problem, c)
        if n_comp > 1:
            errors.append(
                f"the standpoints are not connected in the overlap graph "
                f"(min_overlap_m = {problem.min_overlap_m:g} m): {n_comp} separate groups."
            )
    return errors


def connected_rows(problem: CoverProblem, rows: NDArray[np.int64]) -> bool:
    """Whether ``rows`` induce a connected subgraph of the overlap graph (<= 1 row: yes)."""
    rows = np.unique(np.asarray(rows, np.int64))
    return len(rows) <= 1 or _n_groups(problem, rows) == 1
