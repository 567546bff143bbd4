"""``workbench.Workbench``: the live app driven from code (no browser; see test_notebooks for
the kernel + chromium test)."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner.errors import InfeasibleError, ParameterError, SiteNotFoundError, SolverError
from planner.params import NUMERIC_PARAMETERS, PlanParameters
from workbench import Workbench
from workbench.jupyter import REPO_ROOT, _move_controls, resolve_site_path

SQUARE = REPO_ROOT / "sample_sites" / "square.geojson"


def test_site_paths_resolve_from_anywhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # e.g. a notebook running in notebooks/
    assert resolve_site_path("sample_sites/square.geojson") == SQUARE
    assert resolve_site_path("square") == SQUARE
    assert resolve_site_path(SQUARE) == SQUARE
    (tmp_path / "square").mkdir()  # a folder of that name is not a site file
    assert resolve_site_path("square") == SQUARE
    local = tmp_path / "sample_sites" / "square.geojson"
    local.parent.mkdir()
    local.write_text("{}")
    # a file of that name in the working directory comes first
    assert resolve_site_path("sample_sites/square.geojson") == Path("sample_sites/square.geojson")
    with pytest.raises(SiteNotFoundError, match="campus"):
        resolve_site_path("no_such_site.geojson")


class FakeHandle:
    """A GUI control whose callback (like the app's) re-validates all controls on each set."""

    def __init__(self, value: Any, owner: FakeGui) -> None:
        self._value, self.owner, self.min, self.max = value, owner, -1e9, 1e9

    @property
    def value(self) -> Any:
        return self._value

    @value.setter
    def value(self, v: Any) -> None:
        self._value = v
        self.owner.states.append(self.owner.validate())


class FakeGui:
    def __init__(self, params: PlanParameters) -> None:
        self.states: list[bool] = []
        self.params = {n: FakeHandle(getattr(params, n), self) for n in NUMERIC_PARAMETERS}
        self.connectivity = FakeHandle(params.connectivity, self)
        self.closed_route = FakeHandle(params.closed_route, self)

    def validate(self) -> bool:
        values = {n: h.value for n, h in self.params.items()}
        try:
            PlanParameters(
                **values,
                connectivity=self.connectivity.value,
                closed_route=self.closed_route.value,
            )
        except ParameterError:
            return False
        return True


@pytest.mark.parametrize(
    ("start", "target"),
    [
        ({}, {"min_range_m": 60.0, "max_range_m": 80.0}),  # max must move first
        ({"min_range_m": 60.0, "max_range_m": 80.0}, {"min_range_m": 1.0, "max_range_m": 5.0}),
        ({}, {"min_overlap_m": 10.0, "connectivity": False, "grid_step_m": 2.0}),
    ],
)
def test_controls_move_through_valid_states_only(
    start: dict[str, Any], target: dict[str, Any]
) -> None:
    gui = FakeGui(PlanParameters(**start))

    class FakeApp:
        pass

    app: Any = FakeApp()
    app.gui = gui
    want = PlanParameters(**start).replace(**target)
    _move_controls(app, want)
    assert gui.states and all(gui.states)
    assert len(gui.states) == len(target)  # one set per changed control, none for the others
    assert {n: h.value for n, h in gui.params.items()} == {
        n: getattr(want, n) for n in NUMERIC_PARAMETERS
    }
    assert gui.connectivity.value == want.connectivity


@pytest.fixture(scope="module")
def wb() -> Iterator[Workbench]:
    w = Workbench(SQUARE, params=PlanParameters(min_overlap_m=10.0), backend="thread")
    try:
        yield w
    finally:
        w.close()


def test_first_plan_is_there_and_readable(wb: Workbench) -> None:
    plan = wb.plan
    assert plan is not None and plan["solver"]["status"] == "optimal"
    assert len(plan["standpoints"]) == 3 == len(wb.standpoints)  # the square at 10 m overlap
    assert wb.params.min_overlap_m == 10.0
    assert wb.url.startswith("http://127.0.0.1:") and wb.url in wb.iframe_html()
    assert wb.url in wb._repr_html_() and "square" in repr(wb)


def test_set_params_replans_and_moves_the_controls(wb: Workbench) -> None:
    plan = wb.set_params(connectivity=False)
    assert plan is not None and len(plan["standpoints"]) == 2  # the square without connectivity
    assert wb.app.gui.connectivity.value is False and wb.params.connectivity is False
    plan = wb.set_params(connectivity=True, min_overlap_m=10.0, time_limit_s=30)
    assert len(plan["standpoints"]) == 3 and wb.app.gui.time_limit.value == 30.0
    assert wb.app.gui.params["min_overlap_m"].value == 10.0
    wb.params = PlanParameters(min_overlap_m=10.0, closed_route=False)  # assignment: same path
    assert wb.app.gui.closed_route.value is False and wb.plan["route"]["closed"] is False
    wb.params = PlanParameters(min_overlap_m=10.0)
    with pytest.raises(ParameterError, match="PlanParameters"):
        wb.params = {"min_overlap_m": 5.0}  # type: ignore[assignment]


def test_set_params_reaches_fields_without_a_control(wb: Workbench) -> None:
    # min_gap_m has no GUI control: the value must still reach the session and the plan
    plan = wb.set_params(min_gap_m=0.0)
    assert plan is not None and plan["parameters"]["min_gap_m"] == 0.0
    assert wb.params.min_gap_m == 0.0 and wb.app.session.params.min_gap_m == 0.0
    assert "params" not in vars(wb.app)  # nothing parked on the App itself
    plan = wb.set_params(min_gap_m=0.05)
    assert plan is not None and plan["parameters"]["min_gap_m"] == 0.05


def test_infeasible_params_raise_and_keep_the_plan(wb: Workbench) -> None:
    before = wb.standpoints
    with pytest.raises(InfeasibleError, match=r"20\.0 m"):
        wb.set_params(min_overlap_m=25.0)  # the lone 20 m square links up to 20 m only
    assert np.array_equal(wb.standpoints, before)
    assert wb.last_error is not None
    wb.set_params(min_overlap_m=10.0)
    assert wb.last_error is None


def test_bad_params_change_nothing(wb: Workbench) -> None:
    before = wb.params
    with pytest.raises(ParameterError, match="known: grid_step_m"):
        wb.set_params(overlap=3.0)
    with pytest.raises(ParameterError, match="max_range_m"):
        wb.set_params(max_range_m=0.5)
    with pytest.raises(ParameterError, match="time_limit_s"):
        wb.set_params(time_limit_s=0)
    assert wb.params == before


def test_standpoints_are_writable(wb: Workbench) -> None:
    wb.set_params(min_overlap_m=10.0)
    xy = wb.standpoints
    xy[0] += [0.5, 0.0]
    assert not np.array_equal(wb.standpoints, xy)  # a copy: editing it changes nothing
    wb.standpoints = xy
    assert np.allclose(wb.standpoints, xy)
    plan = wb.plan
    assert plan is not None and plan["solver"]["status"] == "given"
    got = np.array([[s["x"], s["y"]] for s in plan["standpoints"]])
    assert np.allclose(got, xy, atol=1e-3)
    assert plan["route"] is not None
    with pytest.raises(ParameterError, match=r"\(k, 2\)"):
        wb.standpoints = [1.0, 2.0, 3.0]
    with pytest.raises(ParameterError, match="finite"):
        wb.standpoints = [[np.nan, 0.0]]
    wb.set_standpoints(xy[:2], pinned=[True, False])
    assert wb.pinned.tolist() == [True, False]


def test_show_outside_ipython_prints_the_url(wb: Workbench, capsys: Any) -> None:
    wb.show()
    assert wb.url in capsys.readouterr().out


def test_save_html_writes_the_scene(wb: Workbench, tmp_path: Path) -> None:
    out = wb.save_html(tmp_path / "scene.html")
    text = out.read_text(encoding="utf-8")
    assert "__VISER_EMBED_DATA__" in text and len(text) > 100_000


def test_close_stops_the_server_and_is_idempotent() -> None:
    w = Workbench(SQUARE, backend="thread", wait=False)
    port = w.server.get_port()
    with socket.create_connection(("127.0.0.1", port), timeout=5):
        pass
    w.close()
    w.close()
    assert w.closed and "closed" in repr(w)
    with pytest.raises(SolverError, match="closed"):
        w.set_params(min_overlap_m=5.0)
    with pytest.raises(SolverError, match="closed"):
        w.standpoints = [[0.0, 0.0]]
    with pytest.raises(OSError), socket.create_connection(("127.0.0.1", port), timeout=2):
        pass


def test_a_first_plan_too_slow_stops_the_server() -> None:
    with pytest.raises(SolverError, match="did not arrive within 0 s"):
        Workbench(SQUARE, backend="thread", timeout_s=0.0)


def test_a_search_runs_without_waiting_and_stop_keeps_the_best() -> None:
    """``set_params(wait=False)`` returns at once; :attr:`Workbench.solving` reports the running
    connected search (a drawn incumbent, its bound); :meth:`Workbench.stop` ends it and returns
    the kept plan: complete, connected, its bound at most its count."""
    import time

    campus = REPO_ROOT / "sample_sites" / "campus.geojson"
    w = Workbench(
        campus, params=PlanParameters(connectivity=False), time_limit_s=120.0, backend="thread"
    )
    try:
        t0 = time.monotonic()
        assert w.set_params(connectivity=True, wait=False) is None
        assert time.monotonic() - t0 < 5.0  # did not wait for the search
        report = None
        while report is None and time.monotonic() - t0 < 90:
            report = w.solving
            time.sleep(0.05)
        assert report is not None, "no incumbent was drawn within 90 s"
        assert report["standpoints"] >= 6 and report["bound"] <= report["standpoints"]
        plan = w.stop()
        assert plan is not None and w.solving is None
        s = plan["solver"]
        assert s["status"] in ("feasible", "optimal") and s["bound"] <= s["objective"]
        assert s["objective"] == len(plan["standpoints"]) <= report["standpoints"]
        assert plan["network"]["connected"] and plan["coverage"]["uncovered"] == []
        assert w.stop() == plan  # nothing running: the plan shown
    finally:
        w.close()
