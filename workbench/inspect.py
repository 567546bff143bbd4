"""The "inspect" panel: simulated or uploaded point clouds, registration and residuals.

* **Simulate**: the current standpoints are scanned in the extruded site
  (:func:`planner.rehearsal.mesh3d.extrude_site`,
  :func:`planner.rehearsal.scanner.simulate_scans`) and registered
  along the current overlap edges (:func:`planner.rehearsal.registration.register_scans`, the
  anchor at its
  true pose); the registered cloud is compared with the site model
  (:func:`planner.rehearsal.compare.compare`).
* **Upload** a cloud (PLY, PCD, LAS/LAZ, E57, XYZ; :func:`planner.rehearsal.clouds.read_cloud`) in
the
  site's CRS: it is compared with the extruded site; a ``station`` field colours it by station.

The cloud is shown voxel-downsampled (:func:`planner.rehearsal.clouds.display_indices`, at most
``max_points``), coloured by station or by distance to the reference; each station can be
hidden; the residual histogram is a plotly figure; the registration edges are drawn between the
stations coloured by their status (``ok`` green, ``weak`` orange, ``failed`` red,
``inconsistent`` purple) and listed with fitness and RMSE. The full cloud stays in memory for
computation. The heavy work runs in a background thread; results replace the panel's data as a
whole.
"""

from __future__ import annotations

import contextlib
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from planner.errors import ParameterError, PlannerError, SiteFileError
from planner.params import PlanParameters
from planner.site.model import Site

if TYPE_CHECKING:
    from planner.rehearsal.clouds import PointCloud
    from planner.rehearsal.registration import RegistrationResult

#: Largest number of points sent to the browser.
MAX_DISPLAY_POINTS = 200_000
#: Largest accepted cloud upload, bytes.
CLOUD_UPLOAD_LIMIT_BYTES = 200 * 1024 * 1024
CLOUD_SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".e57", ".xyz", ".txt", ".csv", ".bin")
STATUS_RGB = {
    "ok": (30, 160, 60),
    "weak": (245, 150, 20),
    "failed": (220, 30, 30),
    "inconsistent": (140, 60, 200),
}
#: Distinct station colours (tab10).
PALETTE = np.array(
    [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ],
    dtype=np.uint8,
)
COLOUR_MODES = ("station", "distance to reference")
#: Colour of a stale cloud (simulated from standpoints that have changed since).
STALE_RGB = (175, 175, 175)


@dataclass(frozen=True, slots=True, eq=False)
class InspectInput:
    """What a simulation starts from: a snapshot of the host's plan.

    Attributes
    ----------
    site : Site
    standpoints_xy : ndarray, shape (k, 2)
        Site CRS, metres.
    edges : ndarray, shape (e, 2), int64
        Overlap edges (standpoint index pairs) to register along.
    params : PlanParameters
        The scanner's range and incidence limits.
    version : int
        The host's standpoint version (a cloud simulated from an older one is stale).
    """

    site: Site
    standpoints_xy: NDArray[np.float64]
    edges: NDArray[np.int64]
    params: PlanParameters
    version: int


class InspectHost(Protocol):
    """What the panel needs from its host (a workbench session).

    ``server`` is where the panel draws (a viser server or one client: anything with ``gui``,
    ``scene`` and ``atomic()``); ``frame`` maps the site CRS to scene coordinates.
    """

    @property
    def server(self) -> Any: ...

    @property
    def frame(self) -> Any: ...

    def notify(
        self, title: str, body: str, *, color: str | None = None, seconds: float = 8.0
    ) -> None: ...

    def inspect_input(self) -> InspectInput: ...


@dataclass(frozen=True, slots=True, eq=False)
class InspectData:
    """A cloud under inspection.

    Attributes
    ----------
    cloud : PointCloud
        The full cloud in the site CRS (float64), with a ``station`` field when known.
    display : ndarray, shape (k,), int64
        Indices of the voxel-downsampled subset shown.
    voxel_m : float
        Voxel of that subset (0 when the whole cloud is shown).
    distances_m : ndarray, shape (n,)
        Distance of every point to the reference (the extruded site), metres (``inf`` beyond
        the comparison limit).
    stats : planner.rehearsal.compare.DistanceStats
    station_ids : ndarray, shape (s,), int64
        Stations present (empty when the cloud has no ``station`` field).
    station_xy : ndarray, shape (s, 2)
        Their standpoints (site CRS), NaN where unknown.
    registration : RegistrationResult or None
        For simulated scans.
    source : str
        "simulation" or the uploaded file name.
    """

    cloud: PointCloud
    display: NDArray[np.int64]
    voxel_m: float
    distances_m: NDArray[np.float64]
    stats: Any
    station_ids: NDArray[np.int64]
    station_xy: NDArray[np.float64]
    registration: RegistrationResult | None
    source: str

    @property
    def stations(self) -> NDArray[np.int64]:
        """Station of every point, shape (n,) (-1 when unknown)."""
        st = self.cloud.fields.get("station")
        return np.full(len(self.cloud), -1, np.int64) if st is None else np.asarray(st, np.int64)


def _finish(
    cloud: PointCloud,
    reference: Any,
    *,
    station_xy: dict[int, NDArray[np.float64]],
    registration: RegistrationResult | None,
    source: str,
    max_points: int,
    max_distance_m: float | None,
) -> InspectData:
    from planner.rehearsal.clouds import display_indices
    from planner.rehearsal.compare import compare

    if len(cloud) == 0:
        raise SiteFileError(f"{source}: the cloud has no points.")
    cmp = compare(cloud, reference, max_distance_m=max_distance_m)
    idx, voxel = display_indices(cloud.xyz, max_points=max_points)
    st = cloud.fields.get("station")
    ids = np.unique(np.asarray(st, np.int64)) if st is not None else np.zeros(0, np.int64)
    sxy = np.array([station_xy.get(int(i), (np.nan, np.nan)) for i in ids], float).reshape(-1, 2)
    return InspectData(
        cloud, idx, voxel, cmp.distances_m, cmp.stats, ids, sxy, registration, source
    )


def _placed_cloud(scans: Any, result: RegistrationResult | None) -> PointCloud:
    """Every station's points in the CRS: registered stations at their optimised pose, the
    others at their initial (odometry) pose, so a failed registration shows as misalignment.
    Fields ``station`` and ``registered`` (1/0)."""
    from planner.rehearsal.clouds import PointCloud, apply_transform

    xyz, st, reg = [], [], []
    for i, sid in enumerate(scans.station_ids.tolist()):
        ok = result is not None and bool(result.stations.registered[i])
        pose = result.stations.pose[i] if result is not None and ok else scans.initial_poses[i]
        if result is None and len(scans.station_ids) == 1:
            pose, ok = scans.true_poses[i], True  # a single station: nothing to register
        if not np.isfinite(pose).all():
            continue
        xyz.append(apply_transform(pose, scans.clouds[i]) + scans.origin)
        st.append(np.full(len(scans.clouds[i]), sid, np.int32))
        reg.append(np.full(len(scans.clouds[i]), int(ok), np.uint8))
    if not xyz:
        return PointCloud(np.zeros((0, 3)), crs=scans.crs)
    return PointCloud(
        np.concatenate(xyz),
        {"station": np.concatenate(st), "registered": np.concatenate(reg)},
        crs=scans.crs,
    )


def simulate_and_register(
    site: Site,
    standpoints_xy: NDArray[np.float64],
    edges: NDArray[np.int64],
    params: PlanParameters,
    *,
    angular_step_deg: float = 0.5,
    translation_error_m: float = 0.3,
    rotation_error_deg: float = 2.0,
    seed: int = 0,
    max_points: int = MAX_DISPLAY_POINTS,
) -> InspectData:
    """Scan the standpoints in the extruded site, register along ``edges``, compare.

    Parameters
    ----------
    site : Site
    standpoints_xy : ndarray, shape (k, 2)
        Station ``i`` stands at row ``i`` (site CRS, metres).
    edges : ndarray, shape (e, 2)
        Station index pairs to register (the overlap edges).
    params : PlanParameters
        The scanner's range and incidence limits.
    angular_step_deg : float
        Scanner resolution, degrees (coarser is faster).
    """
    from planner.rehearsal.mesh3d import extrude_site
    from planner.rehearsal.registration import register_scans, scan_set_from_simulation
    from planner.rehearsal.scanner import ScannerModel, simulate_scans

    xy = np.asarray(standpoints_xy, float).reshape(-1, 2)
    if len(xy) == 0:
        raise ParameterError("There are no standpoints to simulate: plan or add some first.")
    edges = np.asarray(edges, np.int64).reshape(-1, 2)
    mesh = extrude_site(site)
    scanner = ScannerModel(
        angular_step_deg=angular_step_deg,
        min_range_m=params.min_range_m,
        max_range_m=params.max_range_m,
        max_incidence_deg=params.max_incidence_deg,
    )
    sim = simulate_scans(
        mesh,
        xy,
        scanner=scanner,
        translation_error_m=translation_error_m,
        rotation_error_deg=rotation_error_deg,
        seed=seed,
    )
    scans = scan_set_from_simulation(sim)
    result = register_scans(scans, edges, anchor_pose="true", model=mesh) if len(edges) else None
    cloud = _placed_cloud(scans, result)
    return _finish(
        cloud,
        mesh,
        station_xy={i: xy[i] for i in range(len(xy))},
        registration=result,
        source="simulation",
        max_points=max_points,
        max_distance_m=None,
    )


def inspect_cloud(
    site: Site,
    cloud: PointCloud,
    *,
    standpoints_xy: NDArray[np.float64] | None = None,
    max_points: int = MAX_DISPLAY_POINTS,
    max_distance_m: float | None = 1.0,
) -> InspectData:
    """Compare an uploaded cloud (in the site CRS) with the extruded site.

    Points farther than ``max_distance_m`` from the model (vegetation, cars) are not counted.
    """
    from planner.rehearsal.mesh3d import extrude_site

    if cloud.crs is not None and cloud.crs.upper() != site.crs.upper():
        raise SiteFileError(
            f"The cloud is in {cloud.crs} but the site works in {site.crs}: reproject the cloud "
            "(e.g. with PDAL) or load the site with --crs."
        )
    mesh = extrude_site(site)
    xy = None if standpoints_xy is None else np.asarray(standpoints_xy, float).reshape(-1, 2)
    sxy = {} if xy is None else {i: xy[i] for i in range(len(xy))}
    return _finish(
        cloud,
        mesh,
        station_xy=sxy,
        registration=None,
        source=cloud.source or "upload",
        max_points=max_points,
        max_distance_m=max_distance_m,
    )


def read_uploaded_cloud(name: str, content: bytes, *, limit_bytes: int = CLOUD_UPLOAD_LIMIT_BYTES):
    """Read an uploaded point cloud file (any format :func:`planner.rehearsal.clouds.read_cloud`
    reads)."""
    from planner.rehearsal.clouds import PointCloud, read_cloud

    if len(content) > limit_bytes:
        raise SiteFileError(
            f"The cloud file is {len(content) / 2**20:.0f} MB; the limit is "
            f"{limit_bytes / 2**20:.0f} MB. Downsample it first (e.g. CloudCompare, PDAL)."
        )
    if not name.lower().endswith(CLOUD_SUFFIXES):
        raise SiteFileError(
            f"Unknown point cloud type {name!r}: use PLY, PCD, LAS/LAZ, E57 or XYZ."
        )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(name).name
        path.write_bytes(content)
        cloud = read_cloud(path)
    return PointCloud(cloud.xyz, cloud.fields, crs=cloud.crs, source=name)


def point_colours(
    data: InspectData, mode: str, *, vmax_m: float | None = None
) -> NDArray[np.uint8]:
    """Colours of the displayed points, shape (k, 3): by station or by distance (viridis)."""
    from planner.rehearsal.compare import colour_by_distance

    if mode not in COLOUR_MODES:
        raise ParameterError(f"Colour mode must be one of {COLOUR_MODES}, got {mode!r}.")
    idx = data.display
    if mode == "station":
        st = data.stations[idx]
        rgb = PALETTE[np.mod(np.maximum(st, 0), len(PALETTE))].copy()
        rgb[st < 0] = (150, 150, 150)
        return rgb
    return colour_by_distance(data.distances_m[idx], vmax_m=vmax_m)


def histogram_figure(data: InspectData) -> Any:
    """Plotly histogram of the counted distances (millimetres) with the median and p95."""
    import plotly.graph_objects as go

    d = data.distances_m[np.isfinite(data.distances_m)] * 1000.0
    fig = go.Figure(go.Histogram(x=d, nbinsx=60, marker_color="#3b6fb6"))
    s = data.stats
    for v, name in ((s.median_m, "median"), (s.p95_m, "p95")):
        if np.isfinite(v):
            fig.add_vline(x=v * 1000, line_dash="dash", annotation_text=f"{name} {v * 1000:.1f}")
    fig.update_layout(
        margin={"l": 30, "r": 10, "t": 30, "b": 30},
        height=220,
        title={"text": "Distance to the site model (mm)", "font": {"size": 12}},
        showlegend=False,
    )
    return fig


def edge_table(result: RegistrationResult | None) -> str:
    """The registration's headline, its per-station table (the library's, as shown by
    ``planner register``) and the edges with status, fitness and RMSE, as Markdown."""
    if result is None:
        return "No registration (uploaded cloud or a single station)."
    from planner.rehearsal.registration.report import station_markdown

    e = result.edges
    rows = [
        f"{int(e.a[i])}–{int(e.b[i])}: **{e.status[i]}**, fitness {e.fitness[i]:.3f}, "
        f"RMSE {1000 * e.inlier_rmse_m[i]:.1f} mm"
        for i in range(len(e))
    ]
    return "  \n".join(
        [f"Registration: **{result.headline}**", "", station_markdown(result), "", *rows]
    )


class InspectPanel:
    """GUI folder and scene layer ``/inspect`` of the app (see the module docstring)."""

    def __init__(self, host: InspectHost) -> None:
        self.host = host
        gui = host.server.gui
        self.version: int | None = None  # host version the simulated cloud was made from
        self.stale = False
        self.data: InspectData | None = None
        self._lock = threading.Lock()
        self._busy = False
        self.hidden: set[int] = set()
        self._station_boxes: dict[int, Any] = {}
        self.last_error: str | None = None
        self.layer = host.server.scene.add_frame("/inspect", show_axes=False)
        with gui.add_folder("Inspect clouds", expand_by_default=False):
            self.step = gui.add_slider(
                "Scanner step (°)", min=0.2, max=2.0, step=0.1, initial_value=0.5
            )
            self.simulate_button = gui.add_button("Simulate + register scans")
            self.simulate_button.on_click(lambda _e: self.simulate_async())
            self.upload = gui.add_upload_button("Upload a point cloud")
            self.upload.on_upload(self._on_upload)
            self.colour_by = gui.add_dropdown("Colour by", COLOUR_MODES, initial_value="station")
            self.colour_by.on_update(lambda _e: self.redraw())
            self.show = gui.add_checkbox("Show cloud", True)
            self.show.on_update(lambda e: setattr(self.layer, "visible", bool(e.target.value)))
            self.summary = gui.add_markdown("No cloud yet.")
            self.stations_folder = gui.add_folder("Stations")
            self.histogram = gui.add_plotly(_empty_figure(), aspect=1.6, visible=False)
            self.edges_md = gui.add_markdown("")

    # ---- computing ----------------------------------------------------------------------

    def simulate(self) -> InspectData:
        """Simulate and register the app's current standpoints (blocking)."""
        inp = self.host.inspect_input()
        data = simulate_and_register(
            inp.site,
            inp.standpoints_xy,
            inp.edges,
            inp.params,
            angular_step_deg=float(self.step.value),
        )
        self.set_data(data, version=inp.version)
        return data

    def simulate_async(self) -> threading.Thread | None:
        """Run :meth:`simulate` in a background thread (one at a time)."""
        with self._lock:
            if self._busy:
                self.host.notify("Inspect", "A simulation is already running.")
                return None
            self._busy = True

        def work() -> None:
            try:
                self.host.notify("Inspect", "Simulating and registering scans…", seconds=4)
                self.simulate()
            except PlannerError as exc:
                self._fail(str(exc))
            finally:
                with self._lock:
                    self._busy = False

        t = threading.Thread(target=work, daemon=True, name="workbench-inspect")
        t.start()
        return t

    def load_cloud(self, name: str, content: bytes) -> bool:
        """Inspect an uploaded cloud; on a problem keep the current one and say why."""
        try:
            cloud = read_uploaded_cloud(name, content)
            inp = self.host.inspect_input()
            self.set_data(inspect_cloud(inp.site, cloud, standpoints_xy=inp.standpoints_xy))
        except PlannerError as exc:
            self._fail(f"{name}: {exc}")
            return False
        return True

    def _on_upload(self, event: Any) -> None:
        f = event.target.value
        self.load_cloud(f.name, f.content)

    def _fail(self, message: str) -> None:
        self.last_error = message
        self.host.notify("Inspect failed", message, color="red", seconds=15)

    # ---- display ------------------------------------------------------------------------

    def set_data(self, data: InspectData, *, version: int | None = None) -> None:
        """Show a new cloud (replaces the previous one as a whole); ``version`` is the host's
        standpoint version a simulated cloud was made from (``None``: an uploaded cloud)."""
        self.data = data
        self.version = version
        self.stale = False
        self.hidden = set()
        for box in self._station_boxes.values():
            with contextlib.suppress(Exception):
                box.remove()
        self._station_boxes = {}
        with self.stations_folder:
            for sid in data.station_ids.tolist():
                box = self.host.server.gui.add_checkbox(f"Station {sid}", True)
                box.on_update(lambda e, s=sid: self.toggle_station(s, bool(e.target.value)))
                self._station_boxes[sid] = box
        s = data.stats
        shown = f"{len(data.display):,} of {len(data.cloud):,} points shown" + (
            f" (voxel {data.voxel_m:.2f} m)" if data.voxel_m else ""
        )
        self.summary.content = (
            f"**{data.source}**: {shown}.  \nDistance to the site model: median "
            f"{1000 * s.median_m:.1f} mm, p95 {1000 * s.p95_m:.1f} mm, max {1000 * s.max_m:.0f} "
            f"mm ({s.n:,} points counted)."
        )
        self.histogram.figure = histogram_figure(data)
        self.histogram.visible = True
        self.edges_md.content = edge_table(data.registration)
        self.redraw()

    def clear(self) -> None:
        """Forget the cloud (e.g. when the site changes)."""
        self.data = None
        for box in self._station_boxes.values():
            with contextlib.suppress(Exception):
                box.remove()
        self._station_boxes = {}
        self.summary.content = "No cloud yet."
        self.histogram.visible = False
        self.edges_md.content = ""
        self.version = None
        self.stale = False
        self.host.server.scene.remove_by_name("/inspect/cloud")
        self.host.server.scene.remove_by_name("/inspect/edges")

    def plan_changed(self, version: int) -> None:
        """The host's standpoints changed: a cloud simulated from older ones is greyed and
        marked stale."""
        if self.data is None or self.version is None or self.stale or version == self.version:
            return
        self.stale = True
        self.summary.content = (
            "**Stale** — the plan changed after this simulation: the grey cloud shows the old "
            "standpoints. Press “Simulate + register scans” again.  \n" + self.summary.content
        )
        self.redraw()

    def close(self) -> None:
        """Forget the cloud (the host is closing)."""
        self.data = None

    def toggle_station(self, station_id: int, visible: bool) -> None:
        """Show or hide the points of one station."""
        (self.hidden.discard if visible else self.hidden.add)(int(station_id))
        self.redraw()

    def visible_mask(self) -> NDArray[np.bool_]:
        """Which displayed points are shown (their station is not hidden), shape (k,)."""
        if self.data is None:
            return np.zeros(0, bool)
        st = self.data.stations[self.data.display]
        return ~np.isin(st, np.fromiter(self.hidden, np.int64, len(self.hidden)))

    def redraw(self) -> None:
        """Send the cloud and the registration edges to the scene."""
        data = self.data
        if data is None:
            return
        host = self.host
        scene = host.server.scene
        keep = self.visible_mask()
        idx = data.display[keep]
        rgb = point_colours(data, str(self.colour_by.value))[keep]
        if self.stale:
            rgb = np.broadcast_to(np.array(STALE_RGB, np.uint8), rgb.shape).copy()
        origin = np.array([*host.frame.origin, 0.0])
        pts = (data.cloud.xyz[idx] - origin).astype(np.float32)
        with host.server.atomic():
            scene.add_point_cloud("/inspect/cloud", pts, rgb, point_size=0.06, precision="float32")
            self._draw_edges()

    def _draw_edges(self) -> None:
        data, scene = self.data, self.host.server.scene
        res = data.registration if data is not None else None
        if data is None or res is None or len(res.edges) == 0:
            scene.remove_by_name("/inspect/edges")
            return
        pos = {int(s): xy for s, xy in zip(data.station_ids, data.station_xy, strict=True)}
        segs, cols = [], []
        for i in range(len(res.edges)):
            a, b = int(res.edges.a[i]), int(res.edges.b[i])
            if a not in pos or b not in pos or not np.isfinite([*pos[a], *pos[b]]).all():
                continue
            p = self.host.frame.to_local(np.array([pos[a], pos[b]]), 3.0)
            segs.append(p)
            cols.append(STATUS_RGB.get(res.edges.status[i], (0, 0, 0)))
        if not segs:
            scene.remove_by_name("/inspect/edges")
            return
        colors = np.repeat(np.array(cols, np.uint8)[:, None, :], 2, axis=1)
        scene.add_line_segments("/inspect/edges", np.array(segs, np.float32), colors, thickness=0.3)


def _empty_figure() -> Any:
    import plotly.graph_objects as go

    return go.Figure()
