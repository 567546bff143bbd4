"""The typed plan: :class:`Plan`, one frozen reading of a ``scanplan.plan/1`` document.

A plan travels as JSON (``shared/spec/plan-format.md``); in Python it is a :class:`Plan`, built
by :meth:`Plan.from_dict` (the one place a plan is validated: every malformed field raises an
:class:`~planner.errors.InputFileError` that names the field, says what is wrong and what to
do) and written back by :meth:`Plan.to_dict`. The model is lossless: every key the document
holds, known or not, is kept (unknown ones frozen in ``extra``, in their order), so
``Plan.from_dict(d).to_dict() == d`` for every plan the planner writes, and the JSON text of a
plan written back is byte-identical to the one read.

Arrays are read-only (``flags.writeable = False``); mappings are read-only views
(:class:`types.MappingProxyType`) and JSON lists inside ``extra`` are tuples.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import pyproj
from numpy.typing import NDArray

from planner._validate import MAX_METRIC_ABS_M
from planner.errors import InputFileError, ParameterError
from planner.params import PlanParameters

FORMAT = "scanplan.plan/1"
#: A route polyline passes through a standpoint when a vertex is this close (metres); plans
#: round coordinates to millimetres or centimetres.
VISIT_TOL_M = 0.02
#: Largest distance (metres) between a standpoint's ``x, y`` and its ``lon, lat`` projected
#: into the plan's CRS (plans round lon/lat to 1e-8 degrees, about a millimetre).
LONLAT_TOL_M = 1.0
#: What to do about a malformed plan, appended to every message.
FIX = "Correct that field, or write the plan again with `planner plan`."

_EMPTY: Mapping[str, Any] = MappingProxyType({})


# --------------------------------------------------------------------------------------------
# Small helpers: frozen JSON, read-only arrays, field checks
# --------------------------------------------------------------------------------------------


def _freeze(value: Any) -> Any:
    """JSON value -> immutable (dicts as read-only mappings, lists as tuples)."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    """Inverse of :func:`_freeze`: plain dicts and lists again (fresh copies)."""
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_thaw(v) for v in value]
    return value


def _ro(a: Any, dtype: Any, shape: tuple[int, ...]) -> NDArray[Any]:
    """A read-only copy of ``a`` with ``dtype``, reshaped to ``shape`` (-1 allowed)."""
    out = np.array(a, dtype=dtype).reshape(shape)
    out.flags.writeable = False
    return out


def _short(value: Any, n: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


class _Fields:
    """Reads the fields of one JSON object of a plan, naming each in its error message."""

    def __init__(self, raw: Any, where: str, name: str, known: tuple[str, ...]) -> None:
        if not isinstance(raw, Mapping):
            raise InputFileError(f"{where}: {name} must be a JSON object, got {_short(raw)}. {FIX}")
        self.raw, self.where, self.name = raw, where, name
        self.keys = tuple(raw)
        self.extra = MappingProxyType({k: _freeze(v) for k, v in raw.items() if k not in known})

    def bad(self, key: str, what: str) -> InputFileError:
        got = _short(self.raw.get(key))
        return InputFileError(f"{self.where}: {self.name}.{key} must be {what}, got {got}. {FIX}")

    def number(self, key: str, *, null: bool = False) -> Any:
        """A finite JSON number (kept as given: int or float), or None when absent (or null)."""
        v = self.raw.get(key)
        if v is None and (null or key not in self.raw):
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.bad(key, "a finite number" + (" or null" if null else ""))
        return v

    def integer(self, key: str) -> int | None:
        v = self.raw.get(key)
        if key not in self.raw:
            return None
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.bad(key, "an integer")
        return v

    def string(self, key: str, *, null: bool = False) -> str | None:
        v = self.raw.get(key)
        if v is None and (null or key not in self.raw):
            return None
        if not isinstance(v, str):
            raise self.bad(key, "a string")
        return v

    def boolean(self, key: str) -> bool | None:
        v = self.raw.get(key)
        if key not in self.raw:
            return None
        if not isinstance(v, bool):
            raise self.bad(key, "true or false (a JSON boolean)")
        return v

    def segments(self, key: str) -> NDArray[np.float64] | None:
        """A list of ``[x0, y0, x1, y1]`` rows (finite numbers) as a read-only (q, 4) array."""
        if key not in self.raw:
            return None
        v = self.raw[key]
        rows = v if isinstance(v, list) else None
        if rows is None or not all(
            isinstance(r, list)
            and len(r) == 4
            and all(not isinstance(c, bool) and isinstance(c, (int, float)) for c in r)
            for r in rows
        ):
            raise self.bad(key, "a list of [x0, y0, x1, y1] segments (numbers)")
        out = _ro(rows, np.float64, (-1, 4))
        if not np.isfinite(out).all():
            raise self.bad(key, "a list of segments of finite numbers")
        return out


def _emit(
    keys: tuple[str, ...], extra: Mapping[str, Any], known: Mapping[str, Callable[[], Any]]
) -> dict[str, Any]:
    """The JSON object again: every key in its order, known ones from their typed value."""
    return {k: known[k]() if k in known else _thaw(extra[k]) for k in keys}


def _xy_rows(value: Any, where: str, what: str) -> NDArray[np.float64]:
    """A list of finite ``[x, y]`` pairs as a read-only (p, 2) array."""
    ok = isinstance(value, list) and all(
        isinstance(p, list)
        and len(p) == 2
        and all(not isinstance(c, bool) and isinstance(c, (int, float)) for c in p)
        for p in value
    )
    out = _ro(value, np.float64, (-1, 2)) if ok else None
    if out is None or not np.isfinite(out).all():
        raise InputFileError(
            f"{where}: {what} must be a list of [x, y] pairs of finite numbers (metres in the "
            f"plan's crs), got {_short(value)}. {FIX}"
        )
    return out


def _getter(obj: Any, name: str, then: Callable[[Any], Any] = lambda v: v) -> Callable[[], Any]:
    """``() -> then(obj.name)``: a deferred read of one field (for :func:`_emit`)."""
    return lambda: then(getattr(obj, name))


def _seg_json(a: NDArray[np.float64] | None) -> list[list[float]]:
    return [] if a is None else a.tolist()


# --------------------------------------------------------------------------------------------
# The parts of a plan
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class PlanSite:
    """The plan's ``site`` object: where the plan came from.

    Attributes
    ----------
    name : str or None
    source : str or None
        The site file the plan was made from (as given on the command line).
    notes : tuple of str
        Reader notes (e.g. buildings dropped).
    keys : tuple of str
        The object's keys in their order (for a lossless write).
    extra : mapping
        Keys not listed above (frozen JSON).
    """

    name: str | None
    source: str | None
    notes: tuple[str, ...]
    keys: tuple[str, ...]
    extra: Mapping[str, Any]

    @classmethod
    def from_json(cls, raw: Any, where: str) -> PlanSite:
        f = _Fields(raw, where, "site", ("name", "source", "notes"))
        notes = raw.get("notes", [])
        if not isinstance(notes, list) or not all(isinstance(n, str) for n in notes):
            raise f.bad("notes", "a list of strings")
        return cls(f.string("name"), f.string("source", null=True), tuple(notes), f.keys, f.extra)

    def to_json(self) -> dict[str, Any]:
        known = {"name": lambda: self.name, "source": lambda: self.source}
        return _emit(self.keys, self.extra, {**known, "notes": lambda: list(self.notes)})


@dataclass(frozen=True, slots=True, eq=False)
class PlanRoute:
    """One route of a plan (the ``route`` object, or one of its ``groups``), resolved against
    the standpoints.

    Attributes
    ----------
    order : ndarray, shape (k,), int64
        Standpoint ids in visiting order (read-only).
    closed : bool
        The route returns to its first standpoint.
    length_m : float
        ``length_m`` of the plan (the polyline's length when the plan does not give it), metres.
    polyline : ndarray, shape (p, 2), float64
        The walkable path, plan CRS metres (read-only).
    waypoint_ids : ndarray, shape (w,), int64
        Standpoint id of each waypoint in visiting order; a closed route repeats its start.
    waypoint_rows : ndarray, shape (w,), int64
        Index of each waypoint in the plan's standpoints.
    cumulative_m : ndarray, shape (w,), float64
        Distance walked along the polyline when each waypoint is reached, metres.
    keys : tuple of str
    extra : mapping
        Other keys (``leg_length_m``, ``status``, ``bound``, ``gap``, ``seconds`` ...), frozen.
    """

    order: NDArray[np.int64]
    closed: bool
    length_m: float
    polyline: NDArray[np.float64]
    waypoint_ids: NDArray[np.int64]
    waypoint_rows: NDArray[np.int64]
    cumulative_m: NDArray[np.float64]
    keys: tuple[str, ...]
    extra: Mapping[str, Any]

    @classmethod
    def from_json(
        cls, raw: Any, where: str, name: str, row_of: Mapping[int, int], xy: NDArray[np.float64]
    ) -> PlanRoute:
        f = _Fields(raw, where, name, ("order", "closed", "length_m", "polyline"))
        for key in ("order", "closed", "polyline"):
            if key not in raw:
                raise InputFileError(
                    f"{where}: {name} has no {key!r} (a route needs 'order', 'closed' and "
                    f"'polyline'). {FIX}"
                )
        order = raw["order"]
        if (
            not isinstance(order, list)
            or not order
            or not all(isinstance(o, int) and not isinstance(o, bool) for o in order)
        ):
            raise f.bad("order", "a non-empty list of standpoint ids (integers)")
        missing = [o for o in order if o not in row_of]
        if missing:
            raise InputFileError(
                f"{where}: {name}.order names id {missing[0]}, which is not a standpoint. {FIX}"
            )
        closed = bool(f.boolean("closed"))  # present: checked above
        poly = _xy_rows(raw["polyline"], where, f"{name}.polyline")
        if len(poly) == 0:
            raise InputFileError(f"{where}: {name}.polyline is empty. {FIX}")
        seq = list(order) + ([order[0]] if closed and len(order) > 1 else [])
        rows = np.array([row_of[o] for o in seq], dtype=np.int64)
        cum, total = _visits(poly, xy, rows, seq, closed, f"{where}: {name}.polyline")
        length = f.number("length_m")
        return cls(
            _ro(order, np.int64, (-1,)), closed, total if length is None else length, poly,
            _ro(seq, np.int64, (-1,)), _ro(rows, np.int64, (-1,)), _ro(cum, np.float64, (-1,)),
            f.keys, f.extra,
        )  # fmt: skip

    def to_json(self) -> dict[str, Any]:
        return _emit(
            self.keys,
            self.extra,
            {
                "order": lambda: self.order.tolist(),
                "closed": lambda: self.closed,
                "length_m": lambda: self.length_m,
                "polyline": lambda: self.polyline.tolist(),
            },
        )


def _visits(
    poly: NDArray[np.float64],
    xy: NDArray[np.float64],
    rows: NDArray[np.int64],
    seq: list[int],
    closed: bool,
    where: str,
) -> tuple[NDArray[np.float64], float]:
    """Distance along ``poly`` at which each waypoint is reached, and the polyline's length.

    Each waypoint must be a polyline vertex (within :data:`VISIT_TOL_M`) at or after the last.
    """
    seg = np.hypot(*np.diff(poly, axis=0).T) if len(poly) > 1 else np.zeros(0)
    cum_vertex = np.concatenate([[0.0], np.cumsum(seg)])
    cum = np.zeros(len(rows))
    cur = 0
    for w, r in enumerate(rows):
        hit = np.flatnonzero(np.hypot(*(poly[cur:] - xy[r]).T) <= VISIT_TOL_M)
        if w == len(rows) - 1 and closed and len(rows) > 1:
            hit = hit[-1:]  # the return to the start is the polyline's end
        if len(hit) == 0:
            raise InputFileError(
                f"{where} does not pass through standpoint {seq[w]} at ({xy[r, 0]:.3f}, "
                f"{xy[r, 1]:.3f}) after the previous waypoint (tolerance {VISIT_TOL_M} m). {FIX}"
            )
        cur += int(hit[0])
        cum[w] = cum_vertex[cur]
    return cum, float(cum_vertex[-1])


@dataclass(frozen=True, slots=True, eq=False)
class IgnoredSlivers:
    """``coverage.ignored_slivers``: unscanned stretches shorter than ``min_gap_m``.

    Attributes
    ----------
    count : int or None
        Number of stretches (one around a corner has two segments).
    length_m : float or None
        Their total length, metres.
    segments : ndarray, shape (s, 4), float64, or None
        ``x0, y0, x1, y1`` (plan CRS metres).
    keys, extra
    """

    count: int | None
    length_m: float | None
    segments: NDArray[np.float64] | None
    keys: tuple[str, ...]
    extra: Mapping[str, Any]

    @classmethod
    def from_json(cls, raw: Any, where: str) -> IgnoredSlivers:
        f = _Fields(raw, where, "coverage.ignored_slivers", ("count", "length_m", "segments"))
        return cls(
            f.integer("count"), f.number("length_m"), f.segments("segments"), f.keys, f.extra
        )

    def to_json(self) -> dict[str, Any]:
        return _emit(
            self.keys,
            self.extra,
            {
                "count": lambda: self.count,
                "length_m": lambda: self.length_m,
                "segments": lambda: _seg_json(self.segments),
            },
        )


#: Numeric fields of ``coverage`` (metres, or percent for ``coverage_pct*``).
COVERAGE_NUMBERS = (
    "wall_length_m",
    "unobservable_length_m",
    "unreachable_length_m",
    "observable_length_m",
    "covered_length_m",
    "coverage_pct",
    "coverage_pct_ignoring_slivers",
)
#: Segment-list fields of ``coverage`` (rows ``x0, y0, x1, y1``, plan CRS metres).
COVERAGE_SEGMENTS = ("uncovered", "unobservable", "unreachable")


@dataclass(frozen=True, slots=True, eq=False)
class PlanCoverage:
    """The plan's ``coverage`` summary (the independent evaluation of its standpoints).

    Attributes
    ----------
    wall_length_m, unobservable_length_m, unreachable_length_m, observable_length_m,
    covered_length_m : float or None
        Target wall totals, metres (None: the plan does not give it).
    coverage_pct, coverage_pct_ignoring_slivers : float or None
        Covered share of the observable wall, percent.
    uncovered, unobservable, unreachable : ndarray, shape (q, 4), float64, or None
        Wall stretches ``x0, y0, x1, y1`` (plan CRS metres).
    ignored_slivers : IgnoredSlivers or None
    keys, extra
        Other keys (e.g. ``forbidden_only_length_m``, ``forbidden_only``) frozen.
    """

    wall_length_m: float | None
    unobservable_length_m: float | None
    unreachable_length_m: float | None
    observable_length_m: float | None
    covered_length_m: float | None
    coverage_pct: float | None
    coverage_pct_ignoring_slivers: float | None
    uncovered: NDArray[np.float64] | None
    unobservable: NDArray[np.float64] | None
    unreachable: NDArray[np.float64] | None
    ignored_slivers: IgnoredSlivers | None
    keys: tuple[str, ...]
    extra: Mapping[str, Any]

    @classmethod
    def from_json(cls, raw: Any, where: str) -> PlanCoverage:
        f = _Fields(
            raw, where, "coverage", COVERAGE_NUMBERS + COVERAGE_SEGMENTS + ("ignored_slivers",)
        )
        sl = raw.get("ignored_slivers")
        fields: dict[str, Any] = {k: f.number(k) for k in COVERAGE_NUMBERS}
        fields.update({k: f.segments(k) for k in COVERAGE_SEGMENTS})
        slivers = None if sl is None else IgnoredSlivers.from_json(sl, where)
        return cls(**fields, ignored_slivers=slivers, keys=f.keys, extra=f.extra)

    @property
    def uncovered_length_m(self) -> float:
        """Length of the ``uncovered`` stretches, metres (0 when none are listed)."""
        u = self.uncovered
        return 0.0 if u is None else float(np.hypot(*(u[:, 2:] - u[:, :2]).T).sum())

    def to_json(self) -> dict[str, Any]:
        known: dict[str, Callable[[], Any]] = {k: _getter(self, k) for k in COVERAGE_NUMBERS}
        known.update({k: _getter(self, k, _seg_json) for k in COVERAGE_SEGMENTS})
        sl = self.ignored_slivers
        known["ignored_slivers"] = lambda: None if sl is None else sl.to_json()
        return _emit(self.keys, self.extra, known)


@dataclass(frozen=True, slots=True, eq=False)
class PlanNetwork:
    """The plan's ``network`` object: the overlap graph of its standpoints, re-checked.

    Attributes
    ----------
    connected : bool or None
        One connected overlap graph.
    components : tuple of ndarray (int64), or None
        Connected components (standpoint indices), largest first.
    clearance_violations : tuple of (int, str), or None
        Standpoints that stand where they may not, with the reason.
    rigid_groups : tuple of ndarray (int64), or None
        Components of the standpoints (indices) joined by links whose shared walls fix the
        pose (:mod:`planner.plan.links`), largest first.
    keys, extra
    """

    connected: bool | None
    components: tuple[NDArray[np.int64], ...] | None
    clearance_violations: tuple[tuple[int, str], ...] | None
    rigid_groups: tuple[NDArray[np.int64], ...] | None
    keys: tuple[str, ...]
    extra: Mapping[str, Any]

    @classmethod
    def from_json(cls, raw: Any, where: str) -> PlanNetwork:
        f = _Fields(
            raw,
            where,
            "network",
            ("connected", "components", "clearance_violations", "rigid_groups"),
        )
        groups = {}
        for key in ("components", "rigid_groups"):
            comps = raw.get(key)
            if comps is not None and not (
                isinstance(comps, list)
                and all(isinstance(c, list) and all(_is_int(i) for i in c) for c in comps)
            ):
                raise f.bad(key, "a list of lists of standpoint indices")
            groups[key] = None if comps is None else tuple(_ro(c, np.int64, (-1,)) for c in comps)
        viol = raw.get("clearance_violations")
        if viol is not None and not (
            isinstance(viol, list)
            and all(
                isinstance(v, dict) and _is_int(v.get("id")) and isinstance(v.get("reason"), str)
                for v in viol
            )
        ):
            raise f.bad("clearance_violations", "a list of {id: integer, reason: string}")
        return cls(
            f.boolean("connected"),
            groups["components"],
            None if viol is None else tuple((int(v["id"]), str(v["reason"])) for v in viol),
            groups["rigid_groups"],
            f.keys,
            f.extra,
        )

    def to_json(self) -> dict[str, Any]:
        comps, viol, rigid = self.components, self.clearance_violations, self.rigid_groups
        return _emit(
            self.keys,
            self.extra,
            {
                "connected": lambda: self.connected,
                "components": lambda: None if comps is None else [c.tolist() for c in comps],
                "rigid_groups": lambda: None if rigid is None else [c.tolist() for c in rigid],
                "clearance_violations": lambda: (
                    None if viol is None else [{"id": i, "reason": r} for i, r in viol]
                ),
            },
        )


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


#: Solver fields read as numbers (or null).
SOLVER_NUMBERS = ("objective", "bound", "gap", "seconds", "max_connectable_overlap_m")


@dataclass(frozen=True, slots=True, eq=False)
class SolverInfo:
    """The plan's ``solver`` object.

    Attributes
    ----------
    status : str or None
        ``optimal``, ``feasible``, ``infeasible`` or ``given`` (a checked set).
    objective, bound, gap, seconds : number or None
        Objective (standpoints, or survey seconds), proven lower bound, relative gap, seconds.
    max_connectable_overlap_m : float or None
        Largest ``min_overlap_m`` for which the site is connectable (when computed).
    message : str or None
    keys, extra
        Other keys (``tiles``, ``survey_time``, ``unlinked_wall_groups`` ...) frozen.
    """

    status: str | None
    objective: float | None
    bound: float | None
    gap: float | None
    seconds: float | None
    max_connectable_overlap_m: float | None
    message: str | None
    keys: tuple[str, ...]
    extra: Mapping[str, Any]

    @classmethod
    def from_json(cls, raw: Any, where: str) -> SolverInfo:
        f = _Fields(raw, where, "solver", ("status", "message") + SOLVER_NUMBERS)
        nums: dict[str, Any] = {k: f.number(k, null=True) for k in SOLVER_NUMBERS}
        message = f.string("message", null=True)
        return cls(status=f.string("status"), **nums, message=message, keys=f.keys, extra=f.extra)

    def to_json(self) -> dict[str, Any]:
        known: dict[str, Callable[[], Any]] = {
            k: _getter(self, k) for k in SOLVER_NUMBERS + ("status", "message")
        }
        return _emit(self.keys, self.extra, known)


# --------------------------------------------------------------------------------------------
# The plan
# --------------------------------------------------------------------------------------------

#: Top-level keys :class:`Plan` reads into typed fields (every other key goes to ``extra``).
PLAN_KEYS = (
    "format",
    "crs",
    "site",
    "parameters",
    "standpoints",
    "overlap_edges",
    "route",
    "coverage",
    "network",
    "solver",
    "timings_s",
    "survey_time_s",
)


#: Per-link geometry fields of ``overlap_edges`` (:mod:`planner.plan.links`).
LINK_NUMBERS = ("constraint_m", "rotation_m", "ground_m2", "slide_bearing_deg")


@dataclass(frozen=True, slots=True, eq=False)
class PlanLinks:
    """The shared-wall geometry of each overlap edge (``overlap_edges[j]``'s
    ``constraint_m``, ``rotation_m``, ``ground_m2``, ``slide_bearing_deg``, ``pose_fixed``;
    :mod:`planner.plan.links`). Present when every edge says ``pose_fixed``.

    Attributes
    ----------
    constraint_m, rotation_m : ndarray, shape (m,)
        Eqs. (4) and (6) of :mod:`planner.coverage.registrability`, metres (NaN: not given).
    ground_m2 : ndarray, shape (m,)
        Shared observable ground, square metres (NaN: not given).
    slide_bearing_deg : ndarray, shape (m,)
        Least constrained slide, degrees from grid north in [0, 180) (NaN: not given).
    pose_fixed : ndarray, shape (m,), bool
        The link's shared walls and ground fix the pose.
    """

    constraint_m: NDArray[np.float64]
    rotation_m: NDArray[np.float64]
    ground_m2: NDArray[np.float64]
    slide_bearing_deg: NDArray[np.float64]
    pose_fixed: NDArray[np.bool_]


def _links(raw: list[Any], where: str) -> PlanLinks | None:
    """The per-edge geometry of ``overlap_edges`` (validated), or None when not every edge
    has ``pose_fixed``."""
    if not raw or not all(isinstance(e, Mapping) and "pose_fixed" in e for e in raw):
        return None
    cols: dict[str, list[float]] = {k: [] for k in LINK_NUMBERS}
    fixed = []
    for j, e in enumerate(raw):
        f = _Fields(e, where, f"overlap_edges[{j}]", ())
        for k in LINK_NUMBERS:
            v = f.number(k)
            cols[k].append(math.nan if v is None else float(v))
        fixed.append(f.boolean("pose_fixed"))
    c, r, g, b = (_ro(cols[k], np.float64, (-1,)) for k in LINK_NUMBERS)
    return PlanLinks(c, r, g, b, _ro(fixed, np.bool_, (-1,)))


@dataclass(frozen=True, slots=True, eq=False)
class Plan:
    """A scan plan (``scanplan.plan/1``), validated and typed; build it with
    :meth:`from_dict` (or :func:`planner.plan.planfile.read_plan`).

    Attributes
    ----------
    crs : str
        The plan's metric CRS (e.g. ``"EPSG:32632"``); ``xy`` and every polyline are in it.
    ids : ndarray, shape (n,), int64
        Standpoint ids (unique).
    xy : ndarray, shape (n, 2), float64
        Standpoints, metres in ``crs``.
    lonlat : ndarray, shape (n, 2), float64
        Standpoints, WGS84 degrees (the plan's ``lon, lat``; converted from ``xy`` when the plan
        does not give them).
    edges : ndarray, shape (m, 2), int64
        Overlap edges as pairs of standpoint **indices** (rows of ``xy``); :meth:`edge_ids`
        gives them as ids.
    overlap_m : ndarray, shape (m,), float64
        Shared scanned wall length of each edge, metres (NaN where the plan does not say).
    routes : tuple of PlanRoute
        None, one, or one per reachable group (``route.groups``, or a list of routes).
    route_layout : {"absent", "null", "single", "groups", "list"}
        How ``route`` is written: no key, ``null``, one object, an object with ``groups`` (its
        own fields are ``route_head``), or a list of route objects.
    route_head : PlanRoute or None
        With ``route_layout == "groups"``: the route object around ``groups`` (the first
        group's fields, for readers of one route).
    site : PlanSite or None
    parameters : PlanParameters or None
        The parameters the plan was made with (only the keys the plan gives are written back).
    coverage : PlanCoverage or None
    network : PlanNetwork or None
    solver : SolverInfo or None
    timings_s : mapping of str to float, or None
        Seconds per stage.
    survey_time_s : mapping of str to float, or None
        ``scans``, ``walking``, ``total`` seconds.
    extra : mapping
        Every other top-level key (frozen JSON), e.g. a user's notes.
    keys : tuple of str
        The top-level keys in their order.
    lonlat_given, parameter_keys, standpoint_extra, edge_extra
        What :meth:`to_dict` needs to write the document back as it was: whether standpoints
        had ``lon, lat``; the keys of ``parameters`` (unknown ones in ``parameters_extra``); other
        keys of each standpoint / edge (frozen).
    parameters_extra : mapping
    links : PlanLinks or None
        The shared-wall geometry of each edge, when the plan gives it for every edge (the
        fields stay in ``edge_extra`` for writing back).
    """

    crs: str
    ids: NDArray[np.int64]
    xy: NDArray[np.float64]
    lonlat: NDArray[np.float64]
    edges: NDArray[np.int64]
    overlap_m: NDArray[np.float64]
    routes: tuple[PlanRoute, ...]
    route_layout: str
    route_head: PlanRoute | None
    site: PlanSite | None
    parameters: PlanParameters | None
    coverage: PlanCoverage | None
    network: PlanNetwork | None
    solver: SolverInfo | None
    timings_s: Mapping[str, float] | None
    survey_time_s: Mapping[str, float | None] | None
    extra: Mapping[str, Any]
    keys: tuple[str, ...]
    lonlat_given: bool
    parameter_keys: tuple[str, ...]
    parameters_extra: Mapping[str, Any]
    standpoint_extra: tuple[Mapping[str, Any], ...]
    edge_extra: tuple[Mapping[str, Any], ...]
    links: PlanLinks | None

    # ---- reading ----------------------------------------------------------------------------

    @classmethod
    def from_dict(cls, data: Any, where: str = "Plan") -> Plan:
        """Validate a plan document (parsed JSON) and build the typed plan.

        The rules: an object with ``"format": "scanplan.plan/1"``; ``crs`` a CRS pyproj knows;
        ``standpoints`` a list of objects with a unique integer ``id`` (default: the index),
        finite plausible ``x, y`` and, when given, ``lon, lat`` in WGS84 range within
        :data:`LONLAT_TOL_M` of ``x, y``; ``overlap_edges`` join two standpoint ids;
        every route's ``order`` names standpoints and its ``polyline`` passes through them in
        that order; ``parameters`` valid :class:`~planner.params.PlanParameters`; the known
        fields of ``coverage``, ``network``, ``solver``, ``timings_s``, ``survey_time_s`` have
        their types. Unknown keys are kept.

        Raises
        ------
        InputFileError
            Not a plan, or a field is missing or malformed (the message names it).
        """
        _check_head(data, where)
        crs = data["crs"]
        ids, xy, lonlat, given, sp_extra = _standpoints(data["standpoints"], where, crs)
        row_of = {int(s): r for r, s in enumerate(ids.tolist())}
        edges, overlap, e_extra = _edges(data.get("overlap_edges"), where, row_of)
        layout, routes, head = _routes(data, where, row_of, xy)
        params, pkeys, pextra = _parameters(data.get("parameters"), where)
        site, cov, net, sol = (
            _opt(data, k, where, c)
            for k, c in (
                ("site", PlanSite),
                ("coverage", PlanCoverage),
                ("network", PlanNetwork),
                ("solver", SolverInfo),
            )
        )
        return cls(
            crs, ids, xy, lonlat, edges, overlap, routes, layout, head,
            site, params, cov, net, sol,  # type: ignore[arg-type]
            _numbers(data, "timings_s", where), _numbers(data, "survey_time_s", where, null=True),
            MappingProxyType({k: _freeze(v) for k, v in data.items() if k not in PLAN_KEYS}),
            tuple(data), given, pkeys, pextra, sp_extra, e_extra,
            _links(data.get("overlap_edges") or [], where),
        )  # fmt: skip

    # ---- writing ----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The plan document again (plain dicts and lists, fresh copies): what was read."""
        known: dict[str, Callable[[], Any]] = {
            "format": lambda: FORMAT,
            "crs": lambda: self.crs,
            "standpoints": self._standpoints_json,
            "overlap_edges": self._edges_json,
            "route": self._route_json,
            "parameters": self._parameters_json,
            "timings_s": lambda: None if self.timings_s is None else dict(self.timings_s),
            "survey_time_s": lambda: (
                None if self.survey_time_s is None else dict(self.survey_time_s)
            ),
        }
        for key in ("site", "coverage", "network", "solver"):
            known[key] = _getter(self, key, lambda part: None if part is None else part.to_json())
        return _emit(self.keys, self.extra, known)

    def _standpoints_json(self) -> list[dict[str, Any]]:
        out = []
        for r, (sid, (x, y)) in enumerate(zip(self.ids.tolist(), self.xy.tolist(), strict=True)):
            sp: dict[str, Any] = {"id": sid, "x": x, "y": y}
            if self.lonlat_given:
                sp["lon"], sp["lat"] = self.lonlat[r].tolist()
            sp.update(_thaw(self.standpoint_extra[r]))
            out.append(sp)
        return out

    def _edges_json(self) -> list[dict[str, Any]]:
        ids = self.ids
        out = []
        for j, ((a, b), ov) in enumerate(zip(self.edges.tolist(), self.overlap_m, strict=True)):
            e: dict[str, Any] = {"a": int(ids[a]), "b": int(ids[b])}
            if not math.isnan(ov):
                e["overlap_m"] = float(ov)
            e.update(_thaw(self.edge_extra[j]))
            out.append(e)
        return out

    def _route_json(self) -> Any:
        if self.route_layout == "list":
            return [r.to_json() for r in self.routes]
        if self.route_layout == "groups" and self.route_head is not None:
            return {"groups": [r.to_json() for r in self.routes], **self.route_head.to_json()}
        if self.route_layout == "single":
            return self.routes[0].to_json()
        return None

    def _parameters_json(self) -> Any:
        if self.parameters is None:
            return _thaw(self.parameters_extra) if self.parameter_keys else None
        typed = self.parameters.to_json()
        return {
            k: typed[k] if k in typed else _thaw(self.parameters_extra[k])
            for k in self.parameter_keys
        }

    # ---- reading helpers --------------------------------------------------------------------

    @property
    def n_standpoints(self) -> int:
        return len(self.ids)

    @property
    def status(self) -> str | None:
        """``solver.status`` (None when the plan has no solver object)."""
        return None if self.solver is None else self.solver.status

    @property
    def name(self) -> str:
        """The site's name (``"plan"`` when the plan does not say)."""
        return (self.site.name if self.site is not None else None) or "plan"

    def edge_ids(self) -> NDArray[np.int64]:
        """Overlap edges as standpoint id pairs, shape (m, 2)."""
        return self.ids[self.edges].reshape(-1, 2)

    def row_of(self) -> dict[int, int]:
        """Row of ``xy`` of each standpoint id."""
        return {int(s): r for r, s in enumerate(self.ids.tolist())}

    def visit_of(self) -> dict[int, int]:
        """1-based visit number of each standpoint id (first route that visits it)."""
        out: dict[int, int] = {}
        for part in self.routes:
            ids = part.waypoint_ids
            n = len(ids) - (1 if part.closed and len(ids) > 1 else 0)
            for i, sid in enumerate(ids[:n].tolist()):
                out.setdefault(int(sid), i + 1)
        return out

    def to_lonlat(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Plan CRS metres -> WGS84 ``(lon, lat)``, shape (k, 2) in and out."""
        return _to_lonlat(self.crs, xy)

    def summary(self) -> str:
        """A short human summary (``planner plan`` prints it); see :meth:`Evaluation.summary`."""
        from planner.plan.evaluate import plan_summary

        return plan_summary(self)


# --------------------------------------------------------------------------------------------
# Reading the parts
# --------------------------------------------------------------------------------------------


def _transformer(crs: str, where: str) -> pyproj.Transformer:
    from planner.site.crs import transformer

    try:
        return transformer(crs, "EPSG:4326")
    except pyproj.exceptions.CRSError:
        raise InputFileError(
            f'{where}: crs {_short(crs)} is not a CRS pyproj knows (e.g. "EPSG:32632"). {FIX}'
        ) from None


def _to_lonlat(crs: str, xy: NDArray[np.float64], where: str = "Plan") -> NDArray[np.float64]:
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) == 0:
        return np.zeros((0, 2))
    lon, lat = _transformer(crs, where).transform(xy[:, 0], xy[:, 1])
    out = np.stack([lon, lat], axis=1)
    if not np.isfinite(out).all():
        raise InputFileError(
            f"{where}: some coordinates cannot be converted from {crs} to WGS84: check the "
            f"plan's crs. {FIX}"
        )
    return out


def _check_head(data: Any, where: str) -> None:
    if not isinstance(data, Mapping) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, Mapping) else type(data).__name__
        raise InputFileError(
            f'{where} is not a plan file (expected "format": "{FORMAT}", got {str(got)[:40]!r}).'
        )
    if not isinstance(data.get("crs"), str):
        raise InputFileError(
            f'{where}: crs must be a string naming the plan\'s metric CRS (e.g. "EPSG:32632"), '
            f"got {_short(data.get('crs'))}. {FIX}"
        )
    if not isinstance(data.get("standpoints"), list):
        raise InputFileError(
            f"{where}: standpoints must be a list of {{id, x, y, lon, lat}} objects, got "
            f"{_short(data.get('standpoints'))}. {FIX}"
        )


def _standpoints(
    sps: list[Any], where: str, crs: str
) -> tuple[
    NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], bool, tuple[Mapping[str, Any], ...]
]:
    ids: list[int] = []
    xy: list[tuple[float, float]] = []
    ll: list[tuple[float, float]] = []
    extra = []
    for i, s in enumerate(sps):
        f = _Fields(s, where, f"standpoints[{i}]", ("id", "x", "y", "lon", "lat"))
        sid = f.integer("id")
        sid = i if sid is None else sid
        if sid in ids:
            raise InputFileError(
                f"{where}: standpoint id {sid} appears twice; ids are unique. {FIX}"
            )
        ids.append(sid)
        for k in ("x", "y"):
            v = f.number(k)
            if v is None:
                raise InputFileError(f"{where}: standpoints[{i}] has no {k!r}. {FIX}")
            if abs(v) > MAX_METRIC_ABS_M:
                raise f.bad(k, "a plausible coordinate in metres (in the plan's crs)")
        xy.append((float(s["x"]), float(s["y"])))
        if "lon" in s or "lat" in s:
            lon, lat = f.number("lon"), f.number("lat")
            if lon is None or lat is None or not (-180 <= lon <= 180 and -90 <= lat <= 90):
                key = "lon" if lon is None or not -180 <= lon <= 180 else "lat"
                raise f.bad(key, "WGS84 degrees (lon in [-180, 180], lat in [-90, 90], both)")
            ll.append((float(lon), float(lat)))
        extra.append(f.extra)
    xy_a = _ro(xy, np.float64, (-1, 2))
    given = bool(sps) and len(ll) == len(sps)
    if ll and not given:
        raise InputFileError(
            f"{where}: some standpoints have lon, lat and others not; give them for all or none. "
            + FIX
        )
    _transformer(crs, where)  # a known CRS, even without standpoints
    computed = _to_lonlat(crs, xy_a, where) if len(xy) and not ll else np.zeros((0, 2))
    if given:
        _check_lonlat_agree(np.array(ll), xy_a, crs, where)
    lonlat = _ro(ll if given else computed, np.float64, (-1, 2))
    return _ro(ids, np.int64, (-1,)), xy_a, lonlat, given, tuple(extra)


def _check_lonlat_agree(
    ll: NDArray[np.float64], xy: NDArray[np.float64], crs: str, where: str
) -> None:
    from planner.site.crs import transformer

    x, y = transformer("EPSG:4326", crs).transform(ll[:, 0], ll[:, 1])
    d = np.hypot(np.asarray(x) - xy[:, 0], np.asarray(y) - xy[:, 1])
    bad = np.flatnonzero(~(d <= LONLAT_TOL_M))
    if len(bad):
        i = int(bad[0])
        raise InputFileError(
            f"{where}: standpoints[{i}] lon, lat lie {d[i]:.1f} m from its x, y in {crs} "
            f"(more than {LONLAT_TOL_M} m): the plan's crs or coordinates are wrong. {FIX}"
        )


def _edges(
    raw: Any, where: str, row_of: Mapping[int, int]
) -> tuple[NDArray[np.int64], NDArray[np.float64], tuple[Mapping[str, Any], ...]]:
    raw = [] if raw is None else raw
    if not isinstance(raw, list):
        raise InputFileError(
            f"{where}: overlap_edges must be a list of {{a, b, overlap_m}}, got {_short(raw)}. "
            + FIX
        )
    pairs, overlap, extra = [], [], []
    for j, e in enumerate(raw):
        f = _Fields(e, where, f"overlap_edges[{j}]", ("a", "b", "overlap_m"))
        ab = [f.integer(k) for k in ("a", "b")]
        for k, v in zip("ab", ab, strict=True):
            if v is None or v not in row_of:
                raise f.bad(k, "the id of a standpoint of the plan")
        ov = f.number("overlap_m")
        pairs.append([row_of[int(v)] for v in ab])  # type: ignore[arg-type]
        overlap.append(math.nan if ov is None else float(ov))
        extra.append(f.extra)
    return _ro(pairs, np.int64, (-1, 2)), _ro(overlap, np.float64, (-1,)), tuple(extra)


def _routes(
    data: Mapping[str, Any], where: str, row_of: Mapping[int, int], xy: NDArray[np.float64]
) -> tuple[str, tuple[PlanRoute, ...], PlanRoute | None]:
    if "route" not in data:
        return "absent", (), None
    raw = data["route"]
    if raw is None:
        return "null", (), None
    if isinstance(raw, list):
        parts = [
            PlanRoute.from_json(r, where, f"route[{j}]", row_of, xy) for j, r in enumerate(raw)
        ]
        return "list", tuple(parts), None
    if isinstance(raw, Mapping) and "groups" in raw:
        groups = raw["groups"]
        if not isinstance(groups, list) or not groups:
            raise InputFileError(
                f"{where}: route.groups must be a non-empty list of route objects, got "
                f"{_short(groups)}. {FIX}"
            )
        parts = [
            PlanRoute.from_json(r, where, f"route.groups[{j}]", row_of, xy)
            for j, r in enumerate(groups)
        ]
        head = PlanRoute.from_json(
            {k: v for k, v in raw.items() if k != "groups"}, where, "route", row_of, xy
        )
        return "groups", tuple(parts), head
    return "single", (PlanRoute.from_json(raw, where, "route", row_of, xy),), None


def _parameters(
    raw: Any, where: str
) -> tuple[PlanParameters | None, tuple[str, ...], Mapping[str, Any]]:
    if raw is None:
        return None, (), _EMPTY
    if not isinstance(raw, Mapping):
        raise InputFileError(f"{where}: parameters must be a JSON object, got {_short(raw)}. {FIX}")
    try:
        params = PlanParameters.from_json(dict(raw))
    except (ParameterError, TypeError) as exc:
        raise InputFileError(f"{where}: parameters: {exc} {FIX}") from None
    typed = params.to_json()
    extra = MappingProxyType({k: _freeze(v) for k, v in raw.items() if k not in typed})
    return params, tuple(raw), extra


def _opt(data: Mapping[str, Any], key: str, where: str, cls: Any) -> Any:
    raw = data.get(key)
    return None if raw is None else cls.from_json(raw, where)


def _numbers(
    data: Mapping[str, Any], key: str, where: str, *, null: bool = False
) -> Mapping[str, Any] | None:
    raw = data.get(key)
    if raw is None:
        return None
    f = _Fields(raw, where, key, tuple(raw) if isinstance(raw, Mapping) else ())
    for k in raw:
        f.number(k, null=null)
    return MappingProxyType(dict(raw))
