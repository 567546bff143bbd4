"""Unit tests of the workbench's sessions, worker pool, messages, uploads and start-up (no browser).

Sessions are driven from Python (setting a GUI handle's ``value`` runs its callback in the
calling thread); per-tab isolation is tested with two sessions of one app; the upload guard is
fed the websocket messages a browser (or a hostile client) would send.
"""

from __future__ import annotations

import ast
import json
import math
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import viser
import workbench_fixtures
from viser import _messages
from workbench_fixtures import FAST, SQUARE, second_tab

from planner.params import PlanParameters
from workbench.__main__ import main
from workbench.app import AppOptions, running_app
from workbench.edits import keep_numbering, label_heights, visit_order
from workbench.messages import check_summary, metres, plain
from workbench.runner import PlanJob, PlanRunner, WorkerPool
from workbench.session import Session
from workbench.sites import (
    LARGE_AREA_CANDIDATES,
    candidate_estimate,
    defaults_for,
    parse_bbox_text,
    read_site,
)

ROOT = Path(__file__).resolve().parents[1]
square = workbench_fixtures.square  # shared fixtures (tests/workbench_fixtures.py)
app = workbench_fixtures.app


def osm_town(n: int = 6, *, spacing_m: float = 60.0) -> bytes:
    """An OSM XML extract: ``n`` 12 m x 12 m buildings in a row, ``spacing_m`` apart, at 7.1° E."""
    lat0, lon0 = 50.73, 7.10
    dlat = 1.0 / 111_320.0
    dlon = 1.0 / (111_320.0 * math.cos(math.radians(lat0)))
    nodes, ways, nid = [], [], 1
    for b in range(n):
        x0 = b * spacing_m
        refs = []
        for x, y in ((x0, 0), (x0 + 12, 0), (x0 + 12, 12), (x0, 12)):
            nodes.append(
                f'<node id="{nid}" lat="{lat0 + y * dlat:.8f}" lon="{lon0 + x * dlon:.8f}"/>'
            )
            refs.append(nid)
            nid += 1
        nds = "".join(f'<nd ref="{r}"/>' for r in [*refs, refs[0]])
        ways.append(
            f'<way id="{100 + b}">{nds}<tag k="building" v="yes"/><tag k="height" v="8"/></way>'
        )
    return ('<?xml version="1.0"?><osm version="0.6">' + "".join(nodes + ways) + "</osm>").encode()


# --------------------------------------------------------------------------------------------
# pure helpers
# --------------------------------------------------------------------------------------------


def test_visit_order_labels():
    assert visit_order({"order": [2, 0, 1]}, 3).tolist() == [2, 3, 1]
    assert visit_order(None, 2).tolist() == [0, 0]  # no route yet
    assert visit_order({"order": [1]}, 3).tolist() == [0, 1, 0]


def test_keep_numbering_by_hand():
    a, b, c, d = [0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [5.0, 5.0]
    # old [A, B, C], new [C, D, A]: A keeps 0, C keeps 2, D takes B's free place
    perm = keep_numbering(np.array([a, b, c]), np.array([c, d, a]))
    assert perm.tolist() == [2, 1, 0]
    # more new than old: the extra one is appended
    assert keep_numbering(np.array([a]), np.array([d, a])).tolist() == [1, 0]
    assert sorted(keep_numbering(np.zeros((0, 2)), np.array([a, b])).tolist()) == [0, 1]


def test_label_heights_stack_close_labels():
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [100.0, 0.0]])
    h = label_heights(xy, min_sep_m=6.0, base_m=1.0, step_m=2.0)
    assert h.tolist() == [1.0, 3.0, 5.0, 1.0]  # the far one stays low


def test_plain_messages():
    msg = (
        "Connectivity is infeasible for --min-overlap-m 30 (12424 target wall pieces in 870 "
        "groups); use --no-connectivity or see --out / --json. File '/tmp/tmpab12/x.osm' is bad."
    )
    out = plain(msg)
    assert "--" not in out and "/tmp" not in out and "12424" not in out and "870" not in out
    assert "Min overlap 30" in out and "Connected overlap graph" in out
    assert plain("min_overlap_m must be >= 0") == "Min overlap must be >= 0"
    assert plain("load the site with --crs.") == "load the site with a matching coordinate system."
    assert metres(0.04) == "4 cm" and metres(2.345) == "2.3 m"


def test_no_command_line_flags_in_gui_strings():
    """Every string literal of the GUI modules (not docstrings, not the CLI) is flag-free."""
    offenders = []
    for path in sorted((ROOT / "workbench").glob("*.py")):
        if path.name in ("__main__.py", "messages.py", "screenshot.py", "inspect.py"):
            continue  # the command line, the flag table; inspect's go through notify -> plain
        tree = ast.parse(path.read_text())
        docs = {
            id(n.body[0].value)
            for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and n.body
            and isinstance(n.body[0], ast.Expr)
            and isinstance(n.body[0].value, ast.Constant)
        }
        for node in ast.walk(tree):
            literal = isinstance(node, ast.Constant) and isinstance(node.value, str)
            if literal and id(node) not in docs and " --" in f" {node.value}":
                offenders.append(f"{path.name}:{node.lineno}: {node.value[:60]!r}")
    assert not offenders, offenders


def test_check_summary_in_words(app):
    from planner.pipeline import check

    xy = app.standpoints.xy[:1]
    ev, _ = check(app.site, app.live_params, xy, prepared=app.prepared)
    text = check_summary(
        ev, lonlat=lambda p: np.column_stack([p[:, 0] * 0 + 7.1, p[:, 1] * 0 + 50.7])
    )
    assert "Not scanned" in text and "7.10000° E, 50.70000° N" in text and "of wall" in text
    assert "--" not in text


def test_sites_helpers(square):
    assert parse_bbox_text("7.1, 50.7 7.2,50.8") == (7.1, 50.7, 7.2, 50.8)
    for bad in ("1,2,3", "7.2,50.7,7.1,50.8", "a,b,c,d", "nan,1,2,3"):
        with pytest.raises(ValueError, match=r"(four numbers|west < east)"):
            parse_bbox_text(bad)
    assert defaults_for("square") == PlanParameters(min_overlap_m=10.0)
    assert defaults_for("campus") == PlanParameters() == defaults_for("someone's upload")
    # free ground of the square site: boundary minus the 20 m x 20 m building, per 1.5 m cell
    free = square.boundary.area - 400.0
    assert candidate_estimate(square, 1.5) == int(free / 1.5**2)


def test_read_site_names_the_file_not_a_temporary_path(samples):
    with pytest.raises(ValueError) as err:
        read_site("my town.osm", b"<osm><broken")
    assert "/tmp" not in str(err.value)
    site = read_site("mine.geojson", (samples / "square.geojson").read_bytes())
    assert site.name == "mine" and site.source == "mine.geojson"
    with pytest.raises(ValueError, match="limit"):
        read_site("x.geojson", b" " * 100, limit_bytes=10)


# --------------------------------------------------------------------------------------------
# sessions and the worker pool
# --------------------------------------------------------------------------------------------


def test_sessions_are_isolated(square):
    opts = AppOptions(backend="thread", debounce_s=0.0, shared=False, plan_on_start=False)
    with running_app(square, params=SQUARE, options=opts) as a, second_tab() as other:
        assert a.shared_session is None and a.sessions == {}
        s1 = Session(a, a.server, square, params=SQUARE)
        s2 = Session(a, other, square, params=SQUARE)
        try:
            assert s1.wait_idle(120) and s2.wait_idle(120)
            s1.gui.params["min_overlap_m"].value = 15.0
            s2.gui.connectivity.value = False
            assert s1.wait_idle(120) and s2.wait_idle(120)
            assert s1.plan["parameters"]["min_overlap_m"] == 15.0
            assert s1.plan["parameters"]["connectivity"] is True
            assert s2.plan["parameters"]["min_overlap_m"] == 10.0
            assert s2.plan["parameters"]["connectivity"] is False and len(s2.standpoints) == 2
            s1.move_standpoint(0, s1.standpoints.xy[0] + 2.0)
            assert s1.edited and not s2.edited
            assert s1.runner is not s2.runner and s1.runner.pool is s2.runner.pool is a.pool
        finally:
            s1.close()
            s2.close()
        assert a.pool.in_use == 0  # closed sessions gave their workers back


def test_worker_pool_bounds_concurrent_jobs(square):
    pool = WorkerPool(2, backend="thread")
    done: list[int] = []
    lock = threading.Lock()

    def on_done(gen, job, outcome):
        with lock:
            done.append(job.site_token)

    runners = [PlanRunner(on_done=on_done, debounce_s=0.0, pool=pool) for _ in range(4)]
    try:
        for k, r in enumerate(runners):
            r.submit(PlanJob(square, 100 + k, SQUARE))
        assert all(r.wait_idle(180) for r in runners)
        assert sorted(done) == [100, 101, 102, 103]  # every session got its plan
        assert pool.peak_in_use == 2  # ... but never more than two ran at once
        assert pool.in_use == 0
    finally:
        for r in runners:
            r.close()
        pool.close()
    with pytest.raises(ValueError, match="at least one worker"):
        WorkerPool(0)


def test_a_new_request_cancels_the_sessions_own_old_one(square):
    pool = WorkerPool(1, backend="process")
    got = []
    r = PlanRunner(on_done=lambda g, j, o: got.append((g, o)), debounce_s=0.0, pool=pool)
    try:
        r.submit(PlanJob(square, 1, PlanParameters(grid_step_m=0.5), time_limit_s=600.0))
        deadline = time.monotonic() + 60
        while r.worker_pid is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        gen = r.submit(PlanJob(square, 1, SQUARE))
        assert r.wait_idle(180)
        assert r.cancelled_runs == 1 and [g for g, _ in got] == [gen]
        assert got[0][1].ok
    finally:
        r.close()
        pool.close()


# --------------------------------------------------------------------------------------------
# one source of truth on screen
# --------------------------------------------------------------------------------------------


def test_infeasible_value_reverts_the_controls(app):
    before = app.standpoints.xy.copy()
    gen = app.plan_generation
    app.gui.params["min_overlap_m"].value = 30.0  # above 20 m: no chain of standpoints exists
    assert app.pending and "Pending" in app.gui.pending.content
    assert app.wait_idle(120)
    assert app.plan_generation == gen
    np.testing.assert_array_equal(app.standpoints.xy, before)
    # the controls show the plan drawn again, and the message says what is possible
    assert app.gui.params["min_overlap_m"].value == 10.0 and app.params == app.plan_params
    assert not app.pending and app.gui.pending.content == ""
    assert "largest min overlap that can be connected is 20.0 m" in app.last_error
    assert "controls are back" in app.last_error and "--" not in app.last_error
    assert len(app._markers) == len(app.plan["standpoints"])


def test_reset_restores_the_sites_defaults(app):
    app.gui.params["max_range_m"].value = 30.0
    assert app.wait_idle(120)
    assert app.plan_params.max_range_m == 30.0
    app.gui.time_limit.value = 5.0
    app.reset_parameters()
    assert app.params == defaults_for("square")
    assert app.gui.params["max_range_m"].value == 50.0
    assert app.gui.time_limit.value == FAST.time_limit_s
    assert app.wait_idle(120)
    assert app.plan_params == defaults_for("square")


def test_edited_plan_says_so(app):
    assert "Plan ready" in app.gui.status.content
    app.move_standpoint(0, app.standpoints.xy[0] + 1.0)
    assert "Edited by hand — check or re-optimise" in app.gui.status.content
    assert (
        "Edited by hand" in app.gui.metrics.content
        and "proven fewest" not in app.gui.metrics.content
    )
    app.discard_edits()
    assert "Plan ready" in app.gui.status.content


def test_labels_are_the_visit_order(app):
    order = app.route_json["order"]
    for place, i in enumerate(order, start=1):
        assert app._labels[i].text.split()[0] == str(place)


def test_reoptimise_keeps_the_numbering_of_standpoints_that_stay(app):
    xy = app.standpoints.xy.copy()
    app.select(1)
    app.toggle_pin()  # pin standpoint 1 where it is
    app.reoptimise()
    assert app.wait_idle(120)
    np.testing.assert_allclose(app.standpoints.xy[1], xy[1], atol=1e-6)
    assert app.standpoints.pinned[1]
    ids = [s["id"] for s in app.plan["standpoints"]]
    assert ids == list(range(len(ids)))
    edges = {(e["a"], e["b"]) for e in app.plan["overlap_edges"]}
    assert all(0 <= a < len(ids) and 0 <= b < len(ids) for a, b in edges)


def test_stale_cloud_is_marked(app):
    panel = app.inspect
    panel.step.value = 2.0
    panel.simulate()
    assert panel.data is not None and not panel.stale
    app.move_standpoint(0, app.standpoints.xy[0] + 1.5)
    assert panel.stale and "Stale" in panel.summary.content
    # an unchanged plan does not mark it again; a fresh simulation clears it
    panel.simulate()
    assert not panel.stale and "Stale" not in panel.summary.content


# --------------------------------------------------------------------------------------------
# uploads
# --------------------------------------------------------------------------------------------


def test_osm_upload_asks_for_the_area_before_planning(app):
    gen = app.runner.generation
    assert app.load_upload("town.osm", osm_town(6))
    assert app.site.name == "town" and len(app.site.buildings) == 6
    assert app.plan is None and app.runner.generation == gen + 1  # read, not planned
    assert app.gui.area.visible and app.area.preview is not None
    assert "candidate standpoints" in app.gui.area_info.content
    # type the area around the first two buildings
    from workbench.sites import lonlat_of

    corners = lonlat_of(
        app.site, [app.site.buildings[0].bounds[:2], app.site.buildings[1].bounds[2:]]
    )
    w, s = corners[0] - 0.0003
    e, n = corners[1] + 0.0003
    app.gui.area_bbox.value = f"{w}, {s}, {e}, {n}"
    assert app.area.bbox == pytest.approx((w, s, e, n))
    small = app.area.candidates()
    assert 0 < small < candidate_estimate(app.area.preview, app.params.grid_step_m)
    app.gui.area_bbox.value = "1, 2, 3"
    assert "four numbers" in app.gui.area_info.content
    app.gui.area_bbox.value = f"{w}, {s}, {e}, {n}"
    assert app.area.confirm(wait=True)
    assert len(app.site.buildings) <= 3 and not app.gui.area.visible
    assert app.wait_idle(180)
    assert app.plan is not None or app.last_error is not None  # planned (or said why not)


def test_large_area_warns_with_the_candidate_count(app, monkeypatch):
    import workbench.area as area

    monkeypatch.setattr(area, "LARGE_AREA_CANDIDATES", 10)
    assert app.load_upload("town.osm", osm_town(3))
    assert "Large area" in app.gui.area_info.content
    n = app.area.candidates()
    assert f"{n:,} candidate standpoints" in app.gui.area_info.content
    assert LARGE_AREA_CANDIDATES > 10


def test_upload_guard_refuses_an_oversize_upload_before_buffering(app):
    server: viser.ViserServer = app.server
    handle = app.gui.upload
    uuid = handle._impl.uuid
    states = server.gui._current_file_upload_states
    limit = app.options.upload_limit_bytes
    # declared too large: dropped at the start
    start = _messages.FileTransferStartUpload(uuid, "t1", "huge.osm", "", 5000, 512 * 1024 * 5000)
    server.gui._handle_file_transfer_start(0, start)
    app.guard._on_start(0, start)
    assert "t1" not in states and ("huge.osm", start.size_bytes) in app.guard.refused
    part = _messages.FileTransferPart(uuid, "t1", 0, b"x" * 1024)
    app.guard._on_part(0, part)
    server.gui._handle_file_transfer_part(0, part)
    assert "t1" not in states  # later parts are not buffered
    # a client that lies about the size: dropped as soon as the parts exceed the limit
    lie = _messages.FileTransferStartUpload(uuid, "t2", "liar.osm", "", 10_000, 1000)
    server.gui._handle_file_transfer_start(0, lie)
    app.guard._on_start(0, lie)
    assert "t2" in states
    chunk = b"y" * (limit // 4 + 1)
    for k in range(5):
        p = _messages.FileTransferPart(uuid, "t2", k, chunk)
        app.guard._on_part(0, p)
        server.gui._handle_file_transfer_part(0, p)
        if "t2" not in states:
            break
    assert "t2" not in states and k == 0  # over its declared 1000 bytes with the first part
    assert app.site.name == "square"


def test_the_upload_toast_is_replaced_by_the_apps_answer(app):
    """viser's own "File uploaded successfully" toast is hidden when the app answers."""
    sent = []
    client = SimpleNamespace(
        client_id=7, _websock_connection=SimpleNamespace(queue_message=sent.append)
    )
    handle = app.gui.upload
    start = _messages.FileTransferStartUpload(handle._impl.uuid, "t9", "a.geojson", "", 1, 10)
    app.guard._on_start(7, start)
    app.guard.hide_upload_toast(client, handle)
    assert [type(m).__name__ for m in sent] == ["RemoveNotificationMessage"]
    assert sent[0].uuid == "upload-t9"
    app.guard.hide_upload_toast(client, handle)  # once only
    assert len(sent) == 1


def test_bad_standpoint_file_is_reported_in_words(app):
    assert not app.load_standpoints("mine.csv", b"x,y\nnan,nan\n")
    assert "Standpoints rejected" in app.last_error and "/tmp" not in app.last_error


# --------------------------------------------------------------------------------------------
# start-up errors: one line, exit 2, no hang
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--port", "99999"], "--port must be a number from 1 to 65535"),
        (["--time-limit-s=-5"], "--time-limit-s must be a number of seconds > 0"),
        (["--host", "999.1.1.1"], "is not an IP address"),
        (["--host", "no-such-host.invalid"], "not an address of this machine"),
        (["--workers", "0"], "--workers must be at least 1"),
    ],
)
def test_startup_errors_are_one_line(argv, words, capsys):
    t0 = time.monotonic()
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2 and time.monotonic() - t0 < 20
    assert words in err and err.startswith("error:") and len(err.splitlines()) == 1


def test_nan_site_is_one_line(tmp_path, capsys):
    bad = tmp_path / "nan.geojson"
    feat = {
        "type": "Feature",
        "properties": {"kind": "building", "height": 10},
        "geometry": {
            "type": "Polygon",
            "coordinates": [[[7.1, 50.7], [float("nan"), 50.7], [7.1, 50.71], [7.1, 50.7]]],
        },
    }
    bad.write_text(json.dumps({"type": "FeatureCollection", "features": [feat]}))
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and len(err.splitlines()) == 1


def test_shared_flag_and_default_per_tab():
    from workbench.__main__ import build_parser

    assert build_parser().parse_args([]).shared is False
    assert build_parser().parse_args(["--shared"]).shared is True


def test_scip_noise_is_filtered_in_the_planner_workers(samples):
    """A plan solved in a worker process prints none of SCIP's harmless ERROR lines."""
    import subprocess
    import sys

    script = f"""
from planner.params import PlanParameters
from planner.site.model import load_site
from workbench.runner import PlanJob, PlanRunner

if __name__ == "__main__":
    got = []
    site = load_site({str(samples / "square.geojson")!r})
    r = PlanRunner(on_done=lambda g, j, o: got.append(o), debounce_s=0.0, backend="process")
    r.submit(PlanJob(site, 1, PlanParameters(min_overlap_m=10.0)))
    assert r.wait_idle(180)
    r.close()
    print(got[0].plan["solver"]["status"])
"""
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == "optimal"  # SCIP did run
    assert "SCIPcatchEvent" not in proc.stderr and "gscip_event_handler" not in proc.stderr
