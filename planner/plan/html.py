"""A plan as one self-contained 3D HTML page (``planner export PLAN --html plan.html``).

The page is viser's embedded client with the scene serialized into it
(``viser.ViserServer.scene.as_html()``, viser >= 1.0): one file of about 1–3 MB that any
browser with WebGL opens from disk, without Python or a server. It shows the extruded site
(ground, walls, roofs, obstacles), the boundary and restricted areas, the observable walls left
uncovered (red), the standpoints numbered in visiting order, the overlap edges (orange) and the
route (blue).

viser is an **optional** dependency of :mod:`planner` (the workbench needs it anyway); it is
imported inside :func:`plan_to_html` only, so importing this module, the CLI or the pipeline
never loads it. A temporary viser server bound to 127.0.0.1 on a free port holds the scene
while it is serialized and is stopped before returning. ``planner`` never imports ``workbench``;
the workbench's own "save the scene" is :meth:`workbench.jupyter.Workbench.save_html`.

Coordinates: the scene is the plan's CRS (metres, z up) shifted by a round local origin (the
site's boundary centre rounded to whole metres) so that the browser's float32 keeps millimetres.
"""

from __future__ import annotations

import contextlib
import io
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.errors import InputFileError, InputNotFoundError
from planner.plan.model import Plan
from planner.plan.planfile import read_plan
from planner.site.model import Site, load_site

#: Height of the scanner head (standpoint markers, overlap edges), metres.
SCANNER_Z_M = 1.5
#: Height at which the route and the uncovered walls are drawn, metres.
LINE_Z_M = 0.3
#: Face colours per mesh kind (RGB 0-255): ground, wall, roof, obstacle.
KIND_RGB = {
    "ground": (226, 233, 219),
    "wall": (214, 204, 188),
    "roof": (170, 90, 70),
    "obstacle": (120, 96, 80),
}
STANDPOINT_RGB = (30, 90, 200)
OVERLAP_RGB = (255, 140, 0)
ROUTE_RGB = (20, 80, 235)
UNCOVERED_RGB = (220, 30, 30)
BOUNDARY_RGB = (40, 40, 40)
RESTRICTED_RGB = (235, 120, 40)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence viser's rich console output (banner, "Server stopped") and stdout."""
    import rich

    console = rich.get_console()
    was = console.quiet
    console.quiet = True
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        console.quiet = was


def find_plan_site(plan: Plan | dict[str, Any], plan_path: str | Path | None = None) -> Path:
    """The site file a plan (or a plan dict's ``site`` object) was made from (``site.source``).

    A relative source is looked up from the working directory, then from the plan's folder.

    Raises
    ------
    InputNotFoundError
        The plan names no site file, or the file is not there.
    """
    if isinstance(plan, Plan):
        source = str((plan.site.source if plan.site is not None else None) or "")
    else:
        source = str(((plan.get("site") or {}).get("source")) or "")
    tries = [Path(source)] if source else []
    if source and plan_path is not None and not Path(source).is_absolute():
        tries.append(Path(plan_path).resolve().parent / source)
    for p in tries:
        if p.is_file():
            return p
    said = f"names {source!r}, which is not there" if source else "names no site file"
    raise InputNotFoundError(
        f"The plan {said}: give the site with --site SITE (the .geojson / .osm it was planned on)."
    )


def _rings(geom: Any) -> list[NDArray[np.float64]]:
    import shapely

    out = []
    for part in shapely.get_parts(geom):
        if part.geom_type == "Polygon" and not part.is_empty:
            out += [np.asarray(r.coords)[:, :2] for r in [part.exterior, *part.interiors]]
    return out


def _segments(polylines: list[NDArray[np.float64]], origin: NDArray[np.float64], z: float) -> Any:
    """Consecutive-point segments of polylines, shape (n, 2, 3), float32, local coordinates."""
    segs = [np.stack([p[:-1], p[1:]], axis=1) for p in polylines if len(p) >= 2]
    if not segs:
        return np.zeros((0, 2, 3), np.float32)
    s = np.concatenate(segs) - origin
    return np.concatenate([s, np.full((*s.shape[:2], 1), z)], axis=2).astype(np.float32)


def _draw_site(scene: Any, site: Site, origin: NDArray[np.float64]) -> None:
    from planner.rehearsal.mesh3d import KIND_NAMES, extrude_site

    mesh = extrude_site(site, ground_margin_m=10.0, origin=(origin[0], origin[1], 0.0))
    shift = mesh.origin - np.array([origin[0], origin[1], 0.0])
    for code, kind in enumerate(KIND_NAMES):
        if kind not in KIND_RGB:
            continue
        faces = mesh.faces[mesh.face_kind == code]
        if len(faces) == 0:
            continue
        scene.add_mesh_simple(
            f"/site/{kind}",
            vertices=(mesh.vertices + shift).astype(np.float32),
            faces=faces.astype(np.uint32),
            color=KIND_RGB[kind],
            flat_shading=True,
        )
    scene.add_line_segments(
        "/site/boundary",
        _segments(_rings(site.boundary), origin, 0.05),
        colors=BOUNDARY_RGB,
        thickness=0.25,
    )
    restricted = [r for g in site.restricted for r in _rings(g)]
    if restricted:
        scene.add_line_segments(
            "/site/restricted",
            _segments(restricted, origin, 0.06),
            colors=RESTRICTED_RGB,
            thickness=0.2,
        )


def _draw_plan(scene: Any, view: Plan, origin: NDArray[np.float64]) -> None:
    cov = view.coverage
    uncovered = np.zeros((0, 4)) if cov is None or cov.uncovered is None else cov.uncovered
    if uncovered.size:
        segs = uncovered.reshape(-1, 2, 2)
        scene.add_line_segments(
            "/plan/uncovered",
            _segments(list(segs), origin, LINE_Z_M),
            colors=UNCOVERED_RGB,
            thickness=0.3,
        )
    if len(view.edges):
        ends = view.xy[view.edges]  # (m, 2 ends, 2)
        scene.add_line_segments(
            "/plan/overlap",
            _segments(list(ends), origin, SCANNER_Z_M),
            colors=OVERLAP_RGB,
            thickness=0.18,
        )
    for k, part in enumerate(view.routes):
        if len(part.polyline) >= 2:
            scene.add_line_segments(
                f"/plan/route/{k}",
                _segments([part.polyline], origin, LINE_Z_M),
                colors=ROUTE_RGB,
                thickness=0.3,
            )
    visit = view.visit_of()
    for sid, xy in zip(view.ids.tolist(), view.xy, strict=True):
        pos = (float(xy[0] - origin[0]), float(xy[1] - origin[1]), SCANNER_Z_M)
        scene.add_icosphere(
            f"/plan/standpoints/{sid}", radius=0.8, color=STANDPOINT_RGB, position=pos
        )
        text = f"{visit[sid]}" if sid in visit else f"id {sid}"
        scene.add_label(f"/plan/labels/{sid}", text, position=(pos[0], pos[1], pos[2] + 1.2))


def plan_to_html(
    plan: Plan | dict[str, Any], *, site: Site | None = None, name: str = "plan"
) -> str:
    """The self-contained HTML page of a plan (and of its site, when given).

    Parameters
    ----------
    plan : Plan or dict
        A plan, or a plan dict (``planner plan`` / ``check`` / the workbench; validated with
        :meth:`Plan.from_dict`).
    site : Site, optional
        The site it was planned on, in the plan's CRS: buildings, boundary, restricted areas.
    name : str
        Used in error messages (a dict is validated as ``Plan {name!r}``).

    Returns
    -------
    str
        A complete HTML document (viser's client with the scene embedded).

    Raises
    ------
    InputFileError
        The plan is malformed, the site's CRS differs from the plan's, or viser is missing.
    """
    view = plan if isinstance(plan, Plan) else Plan.from_dict(plan, f"Plan {name!r}")
    if site is not None and site.crs != view.crs:
        raise InputFileError(
            f"The site is in {site.crs} but the plan in {view.crs}: load it with crs={view.crs!r}."
        )
    try:
        import viser
    except ImportError:
        raise InputFileError(
            "Writing HTML needs the optional dependency viser (pip install viser==1.1.1, as "
            "pinned in environment.txt)."
        ) from None
    if site is not None:
        minx, miny, maxx, maxy = site.boundary.bounds
        origin = np.round([0.5 * (minx + maxx), 0.5 * (miny + maxy)])
    elif len(view.xy):
        origin = np.round(view.xy.mean(axis=0))
    else:
        origin = np.zeros(2)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    with _quiet():  # viser prints a banner with its URL
        server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        scene = server.scene
        if site is not None:
            _draw_site(scene, site, origin)
        _draw_plan(scene, view, origin)
        extent = 40.0
        if site is not None:
            minx, miny, maxx, maxy = site.boundary.bounds
            extent = max(maxx - minx, maxy - miny, 20.0)
        server.initial_camera.position = (0.0, -0.9 * extent, 0.8 * extent)
        server.initial_camera.look_at = (0.0, 0.0, 0.0)
        return scene.as_html()
    finally:
        with _quiet():
            server.stop()


def export_html(
    plan: Plan | dict[str, Any] | str | Path,
    out: str | Path,
    *,
    site: Site | str | Path | None = None,
) -> Path:
    """Write :func:`plan_to_html` to ``out``; return its path.

    Parameters
    ----------
    plan : Plan, dict or path
        The plan, a plan dict, or the path of ``plan.json``.
    out : path
        The HTML file to write.
    site : Site or path, optional
        The site; default the file the plan names (``site.source``, see :func:`find_plan_site`).

    Raises
    ------
    InputNotFoundError, InputFileError, OutputFileError
    """
    from planner._files import check_writable, write_text

    target = check_writable(out, what="HTML file")  # before any work
    plan_path = None
    name = "plan"
    if isinstance(plan, (str, Path)):
        plan_path = Path(plan)
        name = plan_path.stem
        plan = read_plan(plan_path)
    elif not isinstance(plan, Plan):
        plan = Plan.from_dict(plan)
    where = find_plan_site(plan, plan_path) if site is None else site
    the_site = where if isinstance(where, Site) else load_site(Path(where), crs=plan.crs)
    text = plan_to_html(plan, site=the_site, name=name)
    return write_text(target, text, what="HTML file")  # atomic (planner._files)
