"""Unit tests of the workbench: the app against an in-process viser server, no browser.

The callbacks are driven from Python (setting a GUI handle's ``value`` runs its ``on_update`` in
the calling thread; gizmo drags and ground clicks call the registered handlers with the event
fields a browser would send) and the tests assert on app state and scene handles.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import urllib.request
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import shapely
import workbench_fixtures
from workbench_fixtures import SQUARE

from planner.params import PlanParameters
from planner.pipeline import check, prepare
from planner.site.model import load_site
from workbench import scene as sc
from workbench.__main__ import _is_loopback, main, parse_bbox
from workbench.app import AppOptions, metrics_markdown, parse_upload, running_app
from workbench.live import (
    OBSERVABLE,
    colour_walls,
    join_visibility,
    overlap_edges,
    standpoint_visibility,
    wall_classes,
)
from workbench.runner import PlanJob, PlanRunner, display_copy

ROOT = Path(__file__).resolve().parents[1]
square = workbench_fixtures.square  # shared fixtures (tests/workbench_fixtures.py)
app = workbench_fixtures.app


@pytest.fixture(scope="module")
def block(samples):
    return load_site(samples / "block.geojson")


def _free_point(app, wall: int = 1, t: float = 3.0, out: float = 6.0):
    """A point ``out`` metres in front of wall ``wall`` at ``t`` metres along it (free space)."""
    walls = app.site.walls
    return walls.point_at(np.array([wall]), np.array([t]))[0] + out * walls.normal[wall]


def _recomputed_colouring(app):
    """Wall colouring of the app's current standpoints, computed from scratch."""
    vis = standpoint_visibility(app.site, app.standpoints.xy, app.live_params)
    return colour_walls(wall_classes(app.site, app.prepared.coverage), vis)


# --------------------------------------------------------------------------------------------
# live evaluation (pure)
# --------------------------------------------------------------------------------------------


def test_live_colouring_agrees_with_planner_check(block):
    params = PlanParameters(connectivity=False)
    prep = prepare(block, params)
    rng = np.random.default_rng(3)
    xy = prep.candidates.xy[rng.choice(len(prep.candidates), 9, replace=False)]
    vis = standpoint_visibility(block, xy, params)
    col = colour_walls(wall_classes(block, prep.coverage), vis)
    ev, _ = check(block, params, xy, prepared=prep)
    assert col.unscanned_length_m == pytest.approx(ev.uncovered_length_m, abs=1e-6)
    assert col.observable_length_m == pytest.approx(ev.observable_length_m, abs=1e-6)
    edges, _ = overlap_edges(vis, params.min_overlap_m)
    assert {tuple(e) for e in edges.tolist()} == {tuple(e) for e in ev.edges.tolist()}
    # the stretches tile every wall exactly once
    per_wall = np.bincount(col.wall, weights=col.t1 - col.t0, minlength=len(block.walls))
    np.testing.assert_allclose(per_wall, block.walls.length, atol=1e-6)
    # counts: a stretch's count is the number of standpoints whose intervals contain it
    mid = 0.5 * (col.t0 + col.t1)
    for k in rng.choice(len(col), 25, replace=False):
        n = sum(
            bool(np.any((w == col.wall[k]) & (a <= mid[k]) & (b >= mid[k])))
            for w, a, b in (vis.of(i) for i in range(len(xy)))
        )
        assert col.count[k] == n


def test_join_visibility_and_colours(block):
    params = PlanParameters()
    xy = np.array([[block.boundary.centroid.x, block.boundary.centroid.y]])
    parts = [standpoint_visibility(block, q, params) for q in np.vstack([xy, xy + 5])]
    joined = join_visibility(parts)
    assert joined.n_viewers == 2
    assert len(joined.wall) == sum(len(p.wall) for p in parts)
    col = colour_walls(wall_classes(block, None), joined)
    rgb = col.colours()
    assert rgb.shape == (len(col), 3) and rgb.dtype == np.uint8
    unscanned = (col.cls == OBSERVABLE) & (col.count == 0)
    assert (rgb[unscanned] == [220, 38, 38]).all()
    assert (rgb[col.count >= 5][:, 1] <= 110).all()  # saturated dark green


# --------------------------------------------------------------------------------------------
# scene builders (pure)
# --------------------------------------------------------------------------------------------


def test_scene_builders(square):
    frame = sc.Frame.for_site(square)
    v, f = sc.extrude(square.buildings, square.building_heights_m, frame)
    assert v[:, 2].max() == pytest.approx(square.building_heights_m.max())
    assert f.max() < len(v)
    # local coordinates are small (float32 keeps millimetres)
    assert np.abs(v[:, :2]).max() < 100
    back = frame.to_site(v[:, :2].astype(float))
    assert shapely.contains_xy(square.buildings[0].buffer(1e-3), back[:, 0], back[:, 1]).all()
    # closed and oriented outwards: the signed volume is footprint area x height
    tri = v[f].astype(float)
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert vol == pytest.approx(square.buildings[0].area * square.building_heights_m[0], rel=1e-6)
    v, f = sc.flat_mesh(square.boundary, frame, 0.0)
    area = 0.5 * np.abs(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 2]).sum()
    assert area == pytest.approx(square.boundary.area, rel=1e-6)
    hit = sc.ray_ground_hit((1.0, 2.0, 10.0), (0.0, 0.0, -1.0))
    np.testing.assert_allclose(hit, [1.0, 2.0, 0.0])
    assert sc.ray_ground_hit((0, 0, 10), (1, 0, 0)) is None
    assert sc.ray_ground_hit((0, 0, 10), (0, 0, 1)) is None
    arrows = sc.route_arrows(np.array([[0.0, 0.0], [30.0, 0.0]]), frame, 0.3, spacing_m=10)
    assert arrows.shape == (3, 2, 3)
    assert (arrows[:, 1, 0] > arrows[:, 0, 0]).all()  # pointing along the route


def test_wall_panels_sit_on_the_facades(square):
    frame = sc.Frame.for_site(square)
    col = colour_walls(wall_classes(square, None), join_visibility([]))
    pan = sc.wall_panels(square.walls, col, frame)
    assert len(pan.positions) == len(square.walls) == 4
    np.testing.assert_allclose(pan.scales[:, 0], square.walls.length, rtol=1e-6)
    np.testing.assert_allclose(pan.scales[:, 2], square.walls.height_m + 0.02, rtol=1e-6)
    # every panel starts at its wall's start (plus the small outward offset)
    start = frame.to_site(pan.positions[:, :2].astype(float))
    d = np.hypot(*(start - square.walls.start).T)
    assert (d < sc.PANEL_OFFSET_M + 1e-3).all()


def test_metrics_markdown():
    text = metrics_markdown(
        n=4,
        n_pinned=1,
        colouring=None,
        plan={
            "solver": {"bound": 3.0, "gap": 0.25, "seconds": 1.5, "status": "feasible"},
            "coverage": {"unobservable_length_m": 2.0, "unreachable_length_m": 0.5},
        },
        route_length_m=120.4,
        route_note="(closed)",
        edited=True,
        n_edges=3,
        connected=False,
    )
    for part in ("4", "1 pinned", "2.0 m", "50 cm", "120.4 m", "NOT one connected", "Edited by"):
        assert part in text
    assert "best found" not in text  # an edited plan does not claim the solver's status
    planned = metrics_markdown(
        n=3,
        n_pinned=0,
        colouring=None,
        plan={"solver": {"bound": 3.0, "gap": 0.0, "seconds": 1.5, "status": "optimal"}},
        route_length_m=None,
        route_note="",
        edited=False,
        n_edges=2,
        connected=True,
    )
    assert "proven fewest" in planned and "At least needed:** 3 standpoints" in planned


# --------------------------------------------------------------------------------------------
# the app
# --------------------------------------------------------------------------------------------


def test_app_draws_site_and_plan(app, square):
    b = app.site_handles["buildings"]
    assert b.vertices[:, 2].max() == pytest.approx(square.building_heights_m.max())
    assert "ground" in app.site_handles and "boundary" in app.site_handles
    assert app.plan["solver"]["status"] == "optimal"
    assert len(app.standpoints) == 3 == len(app.plan["standpoints"])
    assert sorted(app._markers) == [0, 1, 2]
    assert len(app.walls_handle.batched_colors) == len(app.colouring)
    # every target wall is scanned: all panels green (count > 0)
    assert (app.colouring.count[app.colouring.cls == OBSERVABLE] > 0).all()
    assert app.route_polyline is not None and app.route_length_m > 0
    assert "100.0 %" in app.gui.metrics.content
    assert app.selected == 0 and app._gizmo.visible
    assert "0" in app._viewsheds or 0 in app._viewsheds


def test_slider_change_replans(app):
    gen = app.plan_generation
    app.gui.params["min_overlap_m"].value = 15.0
    assert app.wait_idle(120)
    assert app.plan_generation > gen
    assert app.plan["parameters"]["min_overlap_m"] == 15.0
    assert app.params.min_overlap_m == 15.0
    app.gui.connectivity.value = False
    assert app.wait_idle(120)
    assert app.plan["parameters"]["connectivity"] is False
    assert len(app.standpoints) == 2  # the teaching case: 2 without connectivity


def test_infeasible_plan_keeps_the_previous_one(app):
    before = app.standpoints.xy.copy()
    gen = app.plan_generation
    app.gui.params["min_overlap_m"].value = 30.0  # above 20 m: no chain of standpoints exists
    assert app.wait_idle(120)
    assert app.plan_generation == gen
    np.testing.assert_array_equal(app.standpoints.xy, before)
    assert app.last_error is not None and "No plan" in app.last_error
    assert "largest min overlap that can be connected is 20.0 m" in app.last_error
    assert "Planner message" in app.gui.details.content
    assert any(t == "No plan" for t, _ in app.messages)


def test_invalid_parameters_are_reported_not_planned(app):
    gen = app.runner.generation
    app.gui.params["min_range_m"].value = 20.0
    app.gui.params["max_range_m"].value = 10.0  # below min range
    assert app.runner.generation == gen + 1  # only the first change was valid
    assert "Max range" in app.last_error and "_m" not in app.last_error
    assert app.pending and "Not planned" in app.gui.pending.content


def test_drag_updates_coverage_overlap_and_viewshed_live(app):
    before = app.colouring
    walls = app.site.walls
    # 1.2 m in front of the middle of wall 0: this standpoint now sees only a few metres
    far = walls.point_at(np.array([0]), np.array([walls.length[0] / 2]))[0] + 1.2 * walls.normal[0]
    dt = app.move_standpoint(0, far)
    assert dt > 0
    np.testing.assert_allclose(app.standpoints.xy[0], far)
    assert app.edited and app.standpoints.pinned[0]
    # live colouring equals a from-scratch recomputation for the moved set
    ref = _recomputed_colouring(app)
    assert app.colouring.unscanned_length_m == pytest.approx(ref.unscanned_length_m, abs=1e-9)
    scanned = lambda c: float(((c.t1 - c.t0) * c.count).sum())  # noqa: E731
    assert scanned(app.colouring) < scanned(before) - 10.0  # it scans much less now
    assert len(app.walls_handle.batched_colors) == len(app.colouring)
    assert app._viewsheds[0][0] == tuple(far)
    marker = app._markers[0].position
    np.testing.assert_allclose(app.frame.to_site(np.asarray(marker))[0], far, atol=1e-6)
    assert "out of date" in app.route_note
    app.finish_move()
    assert "out of date" not in app.route_note and app.route_length_m > 0
    # "check my plan" gives the same evaluation as planner check
    report = app.check_plan()
    _, ref_report = check(app.site, app.live_params, app.standpoints.xy, prepared=app.prepared)
    assert report["coverage"] == ref_report["coverage"]
    assert report["solver"]["status"] == "given"
    assert "Check of the edited plan" in app.gui.check_report.content


def test_gizmo_events_move_the_selected_standpoint(app):
    app.select(1)
    assert app.selected == 1
    target = app.standpoints.xy[1] + np.array([2.0, -1.0])
    local = app.frame.to_local(target, 0.2)[0]
    event = SimpleNamespace(target=SimpleNamespace(position=tuple(local)), client=None)
    app._on_gizmo_update(event)
    np.testing.assert_allclose(app.standpoints.xy[1], target, atol=1e-9)
    app._on_gizmo_release(event)
    assert app.route_json is not None


def test_drop_inside_a_building_is_flagged(app, square):
    c = square.buildings[0].centroid
    app.move_standpoint(0, (c.x, c.y))
    assert "inside" in app.flags[0]
    assert "⚠" in app._labels[0].text
    assert app._markers[0].color == sc.FLAGGED_RGB
    app.finish_move()
    assert app.route_length_m is None and "not walkable" in app.route_note
    # too close: 0.5 m from the wall with 1 m clearance
    minx = square.buildings[0].bounds[0]
    app.move_standpoint(0, (minx - 0.5, c.y))
    assert "clearance" in app.flags[0]


def test_add_by_clicking_the_ground_and_remove(app):
    n = len(app.standpoints)
    target = app.standpoints.xy[0] + np.array([-15.0, 5.0])
    local = app.frame.to_local(target, 0.0)[0]
    origin = tuple(local + np.array([0.0, 0.0, 30.0]))
    assert app.on_ground_click(origin, (0.0, 0.0, -1.0)) is None  # add mode is off
    app.gui.add_mode.value = True
    i = app.on_ground_click(origin, (0.0, 0.0, -1.0))
    assert i == n and len(app.standpoints) == n + 1
    np.testing.assert_allclose(app.standpoints.xy[i], target, atol=1e-6)
    assert app.standpoints.pinned[i] and app.selected == i
    assert sorted(app._markers) == list(range(n + 1))
    # a click on an existing marker does not add another one on top
    assert app.on_ground_click(origin, (0.0, 0.0, -1.0)) is None
    app.gui.add_mode.value = False
    app.remove_selected()
    assert len(app.standpoints) == n and sorted(app._markers) == list(range(n))
    ref = _recomputed_colouring(app)
    assert app.colouring.unscanned_length_m == pytest.approx(ref.unscanned_length_m, abs=1e-9)


def test_reoptimise_keeps_pinned_standpoints(app):
    pin = _free_point(app)
    app.move_standpoint(0, pin)
    assert 0 not in app.flags
    app.finish_move()
    gen = app.plan_generation
    app.reoptimise()
    assert app.wait_idle(120)
    assert app.plan_generation > gen and not app.edited
    d = np.hypot(*(app.standpoints.xy - pin).T)
    assert d.min() < 1e-3
    assert app.standpoints.pinned[int(np.argmin(d))]
    assert app.plan["coverage"]["coverage_pct"] == 100.0


def test_discard_edits(app):
    planned = app.standpoints.xy.copy()
    app.move_standpoint(0, planned[0] + 3.0)
    app.discard_edits()
    np.testing.assert_array_equal(app.standpoints.xy, planned)
    assert not app.edited


def test_layer_toggles(app):
    app.gui.layers["route"].value = False
    assert app.layers["route"].visible is False
    app.gui.layers["route"].value = True
    assert app.layers["route"].visible is True
    app.gui.all_viewsheds.value = True
    assert set(app._viewsheds) == set(range(len(app.standpoints)))


def test_bad_uploads_keep_the_site(app):
    site = app.site
    assert not app.load_upload("bad.geojson", b"{not json")
    assert app.site is site and "not valid JSON" in app.last_error
    assert not app.load_upload("site.pdf", b"%PDF")
    assert "Unknown file type" in app.last_error
    assert not app.load_upload("points.geojson", json.dumps({"type": "Point"}).encode())
    assert "FeatureCollection" in app.last_error
    big = b" " * (app.options.upload_limit_bytes + 1)
    assert not app.load_upload("big.geojson", big)
    assert "limit" in app.last_error
    assert app.site is site and len(app.standpoints) == 3
    assert sum(t == "Upload rejected" for t, _ in app.messages) == 4
    # the upload button's callback takes the same path (read in the background)
    app.on_upload(
        SimpleNamespace(
            client=None,
            target=SimpleNamespace(
                value=SimpleNamespace(name="x.osm", content=b"<osm><broken"), _impl=None
            ),
        )
    )
    assert app.wait_idle(60)
    assert app.site is site and "Upload rejected" in app.last_error
    assert all("/tmp" not in b for _, b in app.messages)  # no temporary paths


def test_good_upload_replaces_the_site(app, samples):
    text = (samples / "square.geojson").read_bytes()
    assert app.load_upload("my square.geojson", text)
    assert app.site.name == "my square"
    assert app.plan is None and len(app.standpoints) == 0  # planned afresh for the new site
    assert app.wait_idle(120)
    # an uploaded site opens with the paper's defaults (50 m overlap): infeasible on one 20 m
    # building, said in words, and the controls are marked as not planned
    assert app.params == PlanParameters() and app.plan is None
    assert "largest min overlap that can be connected is 20.0 m" in app.last_error
    assert "Not planned" in app.gui.pending.content
    app.gui.params["min_overlap_m"].value = 10.0
    assert app.wait_idle(120)
    assert app.plan is not None and app.plan["site"]["name"] == "my square"
    assert app.gui.site_picker.value == "my square" and not app.pending
    assert ("Site loaded", "my square: 1 buildings.") in app.messages


def test_pick_sample_site_opens_with_its_defaults(square, samples, tmp_path):
    (tmp_path / "square.geojson").write_bytes((samples / "square.geojson").read_bytes())
    (tmp_path / "other.geojson").write_bytes((samples / "square.geojson").read_bytes())
    opts = AppOptions(backend="thread", debounce_s=0.0, samples_dir=tmp_path)
    other = load_site(tmp_path / "other.geojson")
    with running_app(
        other, params=PlanParameters(min_overlap_m=12.0, max_range_m=30.0), options=opts
    ) as a:
        assert a.wait_idle(120)
        assert set(a.gui.site_picker.options) == {"square", "other"}
        a.gui.site_picker.value = "square"
        assert a.site.name == "square"
        # nothing carries over from the other site: the square's documented 10 m overlap
        assert a.params == PlanParameters(min_overlap_m=10.0)
        assert a.gui.params["max_range_m"].value == 50.0
        assert a.wait_idle(120)
        assert a.plan["site"]["name"] == "square" and len(a.standpoints) == 3
        a.load_sample("missing")
        assert a.site.name == "square" and "does not exist" in a.last_error


def test_exports(app):
    name, data = app.export_bytes("plan.json")
    plan = json.loads(data)
    assert name.endswith(".json") and plan["format"] == "scanplan.plan/1"
    name, data = app.export_bytes("geojson")
    gj = json.loads(data)
    kinds = {f["properties"]["kind"] for f in gj["features"]}
    assert {"standpoint", "route"} <= kinds
    name, data = app.export_bytes("csv")
    assert data.decode().splitlines()[0].startswith("order,id,lon,lat")
    name, data = app.export_bytes("gpx")
    assert ET.fromstring(data).tag.endswith("gpx")
    # an edited plan exports the edited standpoints (checked) with the recomputed route
    app.move_standpoint(0, _free_point(app, 2, 5.0, 4.0))
    app.finish_move()
    plan = json.loads(app.export_bytes("plan.json")[1])
    assert plan["solver"]["status"] == "given"
    assert plan["standpoints"][0]["x"] == pytest.approx(app.standpoints.xy[0, 0], abs=1e-3)
    assert plan["route"]["length_m"] == pytest.approx(app.route_length_m, abs=1e-2)
    with pytest.raises(ValueError, match="Unknown export"):
        app.export_bytes("pdf")
    sent = []
    app.on_export(
        SimpleNamespace(
            client=SimpleNamespace(send_file_download=lambda n, d, **kw: sent.append((n, d)))
        ),
        "csv",
    )
    assert sent and sent[0][0].endswith(".csv")


def test_concurrent_drags_and_slider_moves_end_consistent(app):
    """Two 'tabs' hammering drags and sliders: no crash, and the final scene is one plan."""
    errors: list[BaseException] = []
    stop = time.monotonic() + 3.0
    base = app.standpoints.xy[0].copy()

    def dragger(seed: int) -> None:
        rng = np.random.default_rng(seed)
        try:
            while time.monotonic() < stop:
                k = len(app.standpoints)
                if k:
                    app.move_standpoint(int(rng.integers(k)), base + rng.uniform(-8, 8, 2))
        except BaseException as exc:
            errors.append(exc)

    def slider() -> None:
        try:
            for v in (11.0, 12.0, 13.0, 14.0, 12.0, 10.0) * 3:
                app.gui.params["min_overlap_m"].value = v
                time.sleep(0.1)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=dragger, args=(s,)) for s in (1, 2)]
    threads.append(threading.Thread(target=slider))
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors, errors
    assert app.wait_idle(120)
    app.discard_edits()
    # the scene shows exactly the newest plan: parameters, standpoints, colours agree
    assert app.plan["parameters"]["min_overlap_m"] == 10.0
    planned = np.array([[s["x"], s["y"]] for s in app.plan["standpoints"]])
    np.testing.assert_allclose(app.standpoints.xy, planned)
    ref = _recomputed_colouring(app)
    np.testing.assert_array_equal(app.colouring.count, ref.count)
    assert sorted(app._markers) == list(range(len(planned)))


def test_adopting_a_plan_never_writes_over_a_value_on_its_way(app):
    """viser sets a widget's value before its callback runs; a plan adopted in between must
    not put the old value back (the race behind a once-flaky test above)."""
    assert app.wait_idle(120)
    s, h = app.session, app.gui.params["min_overlap_m"]
    planned = app.plan_params
    new = planned.min_overlap_m + 1.0
    with s._lock:
        s._syncing = True  # the value is set, its callback has not run yet
        try:
            h.value = new
        finally:
            s._syncing = False
    s._settle_controls(planned)  # what adopting the newest plan does
    assert h.value == new
    assert app.params.min_overlap_m == planned.min_overlap_m  # not read yet: callback's job
    s.on_param_widget(None)  # the callback arrives and plans the user's value
    assert app.wait_idle(120)
    assert app.plan["parameters"]["min_overlap_m"] == new
    assert h.value == new and not app.pending


# --------------------------------------------------------------------------------------------
# runner
# --------------------------------------------------------------------------------------------


def test_runner_debounces_and_delivers_only_the_newest(square):
    done = []
    runner = PlanRunner(
        on_done=lambda g, j, o: done.append((g, o)), debounce_s=0.4, backend="thread"
    )
    try:
        for ov in (5.0, 6.0, 7.0, 8.0, 10.0):
            runner.submit(PlanJob(square, 1, PlanParameters(min_overlap_m=ov)))
            time.sleep(0.02)
        assert runner.wait_idle(120)
        assert runner.started_runs == 1
        assert [g for g, _ in done] == [5]
        assert done[0][1].ok and done[0][1].plan["parameters"]["min_overlap_m"] == 10.0
    finally:
        runner.close()


def test_process_runner_cancels_a_stale_run(square):
    """A long run (a 400 m x 400 m town on a 1 m grid: ~1 min of geometry) is terminated when a
    newer job starts; only the newer result is delivered."""
    from shapely.geometry import box

    from planner.site.model import site_from_metric

    town = site_from_metric(
        [box(x, y, x + 15, y + 15) for x in range(0, 400, 40) for y in range(0, 400, 40)],
        boundary=box(-10, -10, 410, 410),
    )
    done = []
    runner = PlanRunner(
        on_done=lambda g, j, o: done.append((g, j, o)), debounce_s=0.0, backend="process"
    )
    try:
        runner.submit(PlanJob(town, 1, PlanParameters(grid_step_m=1.0), time_limit_s=600.0))
        time.sleep(5.0)  # the worker has started and is busy with the town
        assert runner.busy and not done
        pid = runner.worker_pid
        gen = runner.submit(PlanJob(square, 2, SQUARE))
        assert runner.wait_idle(120)
        assert runner.cancelled_runs == 1
        assert runner.worker_pid != pid  # the stale worker was terminated and replaced
        assert [g for g, _, _ in done] == [gen]
        assert done[0][2].ok and done[0][1].site is not town
    finally:
        runner.close()


def test_run_errors_are_outcomes_not_exceptions(square):
    done = []
    runner = PlanRunner(on_done=lambda g, j, o: done.append(o), debounce_s=0.0, backend="thread")
    try:
        runner.submit(PlanJob(square, 1, PlanParameters(grid_step_m=0.01)))  # too many
        assert runner.wait_idle(60)
        assert done[0].error_type == "TooManyCandidatesError" and "grid step" in done[0].error
    finally:
        runner.close()


def test_display_copy_is_small_and_enough_for_check(square):
    prep = prepare(square, SQUARE)
    slim = display_copy(prep)
    assert slim.coverage.scan.nnz == 0 and len(slim.coverage.visibility.wall) == 0
    xy = prep.candidates.xy[:3]
    a, _ = check(square, SQUARE, xy, prepared=prep)
    b, _ = check(square, SQUARE, xy, prepared=slim)
    assert a.covered_length_m == b.covered_length_m


# --------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------


def test_cli_helpers(capsys):
    assert parse_bbox("7.1,50.7,7.2,50.8") == (7.1, 50.7, 7.2, 50.8)
    with pytest.raises(Exception, match="four numbers"):
        parse_bbox("1,2,3")
    assert _is_loopback("127.0.0.1") and _is_loopback("localhost") and _is_loopback("::1")
    assert not _is_loopback("0.0.0.0") and not _is_loopback("192.168.1.5")
    assert main(["does/not/exist.geojson", "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert "anyone who can reach this address" in err and "does not exist" in err
    assert main(["does/not/exist.geojson"]) == 2
    assert "anyone" not in capsys.readouterr().err


def test_cli_serves_the_page(samples):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "workbench", str(samples / "square.geojson"), "--port", str(port)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = ""
        t0 = time.monotonic()
        while "open http" not in line and time.monotonic() - t0 < 60:
            line = proc.stdout.readline()
        assert f"open http://127.0.0.1:{port}" in line
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
    finally:
        proc.terminate()
        proc.wait(10)


def test_parse_upload_osm(samples, tmp_path):
    with pytest.raises(ValueError):
        parse_upload("x.osm", b"<osm version='0.6'></osm>")


# --------------------------------------------------------------------------------------------
# inspect panel
# --------------------------------------------------------------------------------------------


def test_inspect_simulate_register_and_display(app):
    from workbench.inspect import COLOUR_MODES, STATUS_RGB, point_colours

    panel = app.inspect
    panel.step.value = 0.5
    data = panel.simulate()
    k = len(app.standpoints)
    assert data.source == "simulation" and len(data.cloud) > 1000
    assert data.station_ids.tolist() == list(range(k))
    assert len(data.display) <= len(data.cloud)
    assert data.registration is not None and len(data.registration.edges) == len(app.edges)
    # the registered simulated cloud lies on the model: median within a few millimetres
    reg = data.registration
    # the square's plan links its stations through one facade each: connected, but the
    # per-station status (issue 11) says the slide along it is not fixed -- and shows it
    assert reg.connected and set(reg.edges.status) <= {"ok", "weak"}
    assert not reg.registrable and "weakly constrained" in reg.headline
    assert data.stats.median_m < 0.01
    assert "points shown" in panel.summary.content and panel.histogram.visible
    assert data.registration.edges.status[0] in app.inspect.edges_md.content
    assert reg.headline in app.inspect.edges_md.content
    assert "| station | status |" in app.inspect.edges_md.content
    assert set(panel._station_boxes) == set(range(k))
    # hide station 1: its points disappear from the display
    panel._station_boxes[1].value = False
    keep = panel.visible_mask()
    assert not (data.stations[data.display][keep] == 1).any()
    assert (data.stations[data.display][~keep] == 1).all()
    panel._station_boxes[1].value = True
    assert panel.visible_mask().all()
    by_station = point_colours(data, COLOUR_MODES[0])
    by_dist = point_colours(data, COLOUR_MODES[1])
    assert by_station.shape == by_dist.shape == (len(data.display), 3)
    assert not np.array_equal(by_station, by_dist)
    panel.colour_by.value = COLOUR_MODES[1]
    assert set(STATUS_RGB) >= set(data.registration.edges.status)


def test_inspect_uploaded_cloud_and_bad_files(app, tmp_path):
    from planner.rehearsal.clouds import PointCloud, write_cloud

    panel = app.inspect
    # points on the square's west wall (in the site CRS), 1 cm off, plus a far outlier
    w = app.site.walls
    t = np.linspace(0.5, w.length[0] - 0.5, 400)
    xy = w.point_at(np.zeros(len(t), np.int64), t) + 0.01 * w.normal[0]
    xyz = np.column_stack([xy, np.linspace(0.5, 8, len(t))])
    xyz = np.vstack([xyz, [[xy[0, 0] - 12, xy[0, 1], 6.0]]])  # 6 m above open ground
    path = write_cloud(tmp_path / "wall.ply", PointCloud(xyz, crs=app.site.crs))
    assert panel.load_cloud("wall.ply", path.read_bytes())
    d = panel.data
    assert d.source == "wall.ply" and len(d.cloud) == 401 and d.registration is None
    assert d.stats.median_m == pytest.approx(0.01, abs=2e-3)
    assert d.stats.n == 400  # the far point (beyond 1 m of the model) is not counted
    assert "No registration" in panel.edges_md.content
    assert not panel.load_cloud("x.pdf", b"%PDF")
    assert "Unknown point cloud type" in panel.last_error
    assert not panel.load_cloud("broken.ply", b"ply\nformat nonsense\n")
    assert panel.data is d  # the previous cloud stays
    other = write_cloud(tmp_path / "other.ply", PointCloud(xyz, crs="EPSG:25832"))
    assert not panel.load_cloud("other.ply", other.read_bytes())
    assert "reproject" in panel.last_error


def test_load_an_experts_standpoints_and_check_them(app, tmp_path):
    xy = np.array([_free_point(app, 0, 10.0, 8.0), _free_point(app, 2, 10.0, 8.0)])
    csv = "x,y\n" + "\n".join(f"{x:.3f},{y:.3f}" for x, y in xy)
    assert app.load_standpoints("expert.csv", csv.encode())
    np.testing.assert_allclose(app.standpoints.xy, xy, atol=1e-3)
    assert app.edited and not app.standpoints.pinned.any()
    report = app.check_plan()
    ev, ref = check(app.site, app.live_params, app.standpoints.xy, prepared=app.prepared)
    assert report["coverage"] == ref["coverage"] and report["coverage"]["coverage_pct"] < 100
    assert app.colouring.unscanned_length_m == pytest.approx(ev.uncovered_length_m, abs=1e-6)
    assert not app.load_standpoints("bad.csv", b"a,b\n1,2\n")
    assert "x,y" in app.last_error and len(app.standpoints) == 2


def test_links_predicted_to_slide_are_red_and_named(app):
    """The square's 3-standpoint plan at 10 m: each link shares one straight facade (the lone
    box has no pair of standpoints seeing walls facing two ways), so both links are rated
    sliding (planner.plan.links), drawn on /overlap/sliding and named in the metrics; under
    ``geometry`` the same standpoints are not one network."""
    names = app.target.scene._handle_from_node_name
    assert app.links is not None and len(app.links.pose_fixed) == len(app.edges) == 2
    assert not app.links.pose_fixed.any()
    assert "/overlap/sliding" in names and "/overlap/edges" not in names
    text = app.gui.metrics.content
    assert "**Predicted to slide:** 2 of 2 links" in text and "3 rigid groups" in text
    assert "one network by shared wall length" in text  # by length, as the plan was made
    app.session.plan_params = app.live_params.replace(registrability="geometry")
    assert not app._connected()
    # while a standpoint is dragged the links are not rated (nothing stale is shown)
    xy = app.standpoints.xy[0] + np.array([0.5, 0.0])
    app.move_standpoint(0, xy)
    assert app.links is None and "Predicted to slide" not in app.gui.metrics.content
    app.finish_move()
    assert app.links is not None and len(app.links.pose_fixed) == len(app.edges)
