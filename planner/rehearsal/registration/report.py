"""Texts of a registration: the headline, the per-station table, the edge messages.

The CLI summary, ``planner register --json`` and the workbench's Inspect panel all render
:func:`station_rows` (via :meth:`RegistrationResult.station_table`), so they show one table.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from planner.rehearsal.registration.options import (
    STATION_INCONSISTENT,
    STATION_NOT_REGISTERED,
    STATION_REGISTERED,
    STATION_WEAK,
)

if TYPE_CHECKING:
    from planner.rehearsal.registration.results import EdgeResults, RegistrationResult


def _num(x: float, nd: int) -> float | None:
    return None if not np.isfinite(x) else round(float(x), nd)


def _vec(v: NDArray[np.float64]) -> list[float | None] | None:
    return None if not np.isfinite(v).all() else [_num(c, 3) for c in v]


def station_rows(result: RegistrationResult) -> list[dict[str, Any]]:
    """One dict per station: status, reason, conditioning, loop check, model and true errors."""
    s = result.stations
    return [
        {
            "id": int(s.station_id[i]),
            "status": s.status[i],
            "reason": s.reason[i],
            "registered": bool(s.registered[i]),
            "points": int(s.n_points[i]),
            "sigma_translation_m": _num(s.sigma_translation_m[i], 6),
            "weak_translation_world": _vec(s.weak_translation_world[i]),
            "sigma_rotation_deg": _num(s.sigma_rotation_deg[i], 5),
            "weak_rotation_axis_world": _vec(s.weak_rotation_axis_world[i]),
            "cycle_checked": bool(s.cycle_checked[i]),
            "model_p50_m": _num(s.model_p50_m[i], 4),
            "model_p95_m": _num(s.model_p95_m[i], 4),
            "error_m": _num(s.error_m[i], 5),
            "error_deg": _num(s.error_deg[i], 4),
            "initial_error_m": _num(s.initial_error_m[i], 4),
            "initial_error_deg": _num(s.initial_error_deg[i], 3),
        }
        for i in range(len(s.station_id))
    ]


def _fmt(x: float | None, scale: float = 1.0, nd: int = 4) -> str:
    if x is None:
        return "-"
    return f"{x * scale:.{nd}f}"


def station_markdown(result: RegistrationResult) -> str:
    """The per-station table as Markdown (CLI summary and workbench)."""
    lines = [
        "| station | status | sigma mm / deg | loop | model p50 / p95 mm | error mm / deg | why |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in station_rows(result):
        sigma = (
            "anchor"
            if r["id"] == result.anchor_id
            else f"{_fmt(r['sigma_translation_m'], 1000, 2)} / {_fmt(r['sigma_rotation_deg'])}"
        )
        model = (
            f"{_fmt(r['model_p50_m'], 1000, 1)} / {_fmt(r['model_p95_m'], 1000, 1)}"
            if r["model_p50_m"] is not None
            else "-"
        )
        err = (
            f"{_fmt(r['error_m'], 1000, 2)} / {_fmt(r['error_deg'], 1, 4)}"
            if r["error_m"] is not None
            else "-"
        )
        lines.append(
            f"| {r['id']} | {r['status']} | {sigma} | "
            f"{'yes' if r['cycle_checked'] else 'no'} | {model} | {err} | {r['reason']} |"
        )
    return "\n".join(lines)


def _crs_xy(result: RegistrationResult, i: int) -> NDArray[np.float64]:
    return result.stations.pose[i][:2, 3] + result.origin[:2]


def advice(result: RegistrationResult, i: int) -> str:
    """What to do about station index ``i`` (not ``registered``)."""
    st = result.stations
    status = st.status[i]
    if status == STATION_NOT_REGISTERED:
        return (
            "re-plan with connectivity (or a smaller --min-overlap-m) so that an overlap edge "
            "links it, or add a standpoint between it and the network"
        )
    ok = np.flatnonzero(np.array([s == STATION_REGISTERED for s in st.status]))
    where = ""
    if len(ok) and np.isfinite(st.pose[i]).all():
        here = _crs_xy(result, i)
        near = min(ok, key=lambda j: float(np.linalg.norm(_crs_xy(result, int(j)) - here)))
        mid = 0.5 * (here + _crs_xy(result, int(near)))
        where = f" near ({mid[0]:.1f}, {mid[1]:.1f})"
    if status == STATION_WEAK:
        return (
            f"add a standpoint{where} that sees walls facing across the weak direction, or "
            "re-plan with --registrability geometry (or a larger --min-overlap-m)"
        )
    return (
        f"check its scan and initial pose (ICP may have converged to a wrong alignment); a "
        f"standpoint{where} closing a loop lets the network cross-check it"
    )


def headline(result: RegistrationResult) -> str:
    """``registered: all N stations`` only when every station is; else name them."""
    st = result.stations
    if result.registrable:
        return f"registered: all {len(st.station_id)} stations"
    parts = []
    for status in (STATION_NOT_REGISTERED, STATION_INCONSISTENT, STATION_WEAK):
        ids = result.ids_with_status(status)
        if ids:
            parts.append(f"{status}: station(s) {ids}")
    return "NOT registered -- " + "; ".join(parts)


def station_messages(result: RegistrationResult) -> list[str]:
    """One message per station that is not ``registered``: status, why, what to do."""
    st = result.stations
    return [
        f"station {int(st.station_id[i])} is {st.status[i]} ({st.reason[i]}): {advice(result, i)}."
        for i in range(len(st.station_id))
        if st.status[i] != STATION_REGISTERED
    ]


def edge_messages(e: EdgeResults, weak_eigenvalue: float) -> list[str]:
    """Messages about failed, inconsistent and weak edges."""
    out = []
    for j in range(len(e)):
        pair = f"edge {e.a[j]}-{e.b[j]}"
        if e.status[j] == "failed":
            out.append(
                f"{pair} failed to register (fitness {e.fitness[j]:.3f}, inlier RMSE "
                f"{e.inlier_rmse_m[j] * 1000:.1f} mm); it was left out of the pose graph."
            )
        elif e.status[j] == "inconsistent":
            by = (
                f"by {e.graph_residual_m[j] * 1000:.0f} mm"
                if np.isfinite(e.graph_residual_m[j])
                else "(it would join otherwise separate stations)"
            )
            out.append(
                f"{pair} registered (fitness {e.fitness[j]:.3f}) but the rest of the network "
                f"contradicts it {by}: ICP converged to a wrong alignment; it was left out of "
                "the pose graph."
            )
        elif e.status[j] == "weak":
            out.append(f"{pair} is weakly constrained: {_weak_what(e, j, weak_eigenvalue)}.")
    return out


def _weak_what(e: EdgeResults, j: int, weak_eigenvalue: float) -> str:
    what = []
    if e.translation_eigenvalues[j, 0] < weak_eigenvalue:
        if e.horizontal_eigenvalues[j, 0] < weak_eigenvalue:
            d = e.weak_horizontal_world[j]
            what.append(
                f"the shared walls all face one way (horizontal spread "
                f"{e.horizontal_eigenvalues[j, 0]:.4f}): a slide along ({d[0]:+.2f}, "
                f"{d[1]:+.2f}) is barely fixed"
            )
        else:
            d = e.weak_translation_world[j]
            vertical = " (vertical: too little shared ground)" if abs(d[2]) > 0.9 else ""
            what.append(
                f"a slide along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) is barely fixed{vertical}"
            )
        what[-1] += f" (smallest translation eigenvalue {e.translation_eigenvalues[j, 0]:.4f})"
    if e.rotation_eigenvalues[j, 0] < weak_eigenvalue:
        d = e.weak_rotation_axis_world[j]
        what.append(
            f"a rotation about ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) is barely fixed (smallest "
            f"rotation eigenvalue {e.rotation_eigenvalues[j, 0]:.4f}: the shared walls are short "
            "or close together for the scan's range)"
        )
    return "; ".join(what)
