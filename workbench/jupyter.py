"""The live workbench inside a notebook (JupyterLab, Jupyter Notebook, VS Code).

>>> from workbench import Workbench
>>> wb = Workbench("sample_sites/campus.geojson")   # serves the app, plans the site
>>> wb.show()                                         # the live app inline (an IFrame)
>>> wb.set_params(min_overlap_m=40)                   # re-plan from code; the GUI follows
>>> wb.plan["solver"]["objective"], wb.standpoints    # read the result
>>> wb.standpoints = wb.standpoints + [1.0, 0.0]      # edit from code; the scene follows
>>> wb.close()                                        # or let the kernel end

A :class:`Workbench` owns a :class:`viser.ViserServer` and the :class:`~workbench.app.App` on
it. Unlike :func:`workbench.app.running_app` (a context manager that stops the server when its
``with`` block, i.e. the cell, ends), the server lives until :meth:`Workbench.close` or the end of
the Python process (a :func:`weakref.finalize` hook stops it at interpreter exit).

The inline view is an IFrame of the server's URL, so the browser showing the notebook must reach
that address: fine for a local JupyterLab or VS Code; for a remote kernel forward the port (VS
Code does it for you) or pass ``host=`` (binding beyond 127.0.0.1 lets anyone on the network use
the app). viser's own ``server.scene.show()`` embeds only a static snapshot of the scene without
the GUI and callbacks; :meth:`Workbench.save_html` writes that snapshot to a file.
"""

from __future__ import annotations

import contextlib
import html
import socket
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import viser
from numpy.typing import NDArray

from planner.errors import (
    InfeasibleError,
    ParameterError,
    SiteFileError,
    SiteNotFoundError,
    SolverError,
)
from planner.params import NUMERIC_PARAMETERS, PlanParameters
from planner.site.model import Site, load_site
from workbench.app import SAMPLES_DIR, App, AppOptions, build_app

#: The repository root: relative site paths that do not exist from the working directory are
#: also looked up here (notebooks run in ``notebooks/``, the samples live in ``sample_sites/``).
REPO_ROOT = SAMPLES_DIR.parent


def resolve_site_path(site: str | Path) -> Path:
    """The file meant by ``site``: a path, a path relative to the repository, or a sample name.

    Parameters
    ----------
    site : str or Path
        ``"sample_sites/campus.geojson"``, an absolute path, or a sample's stem (``"campus"``).

    Raises
    ------
    SiteNotFoundError
        None of the three readings names an existing file.
    """
    p = Path(site).expanduser()
    candidates = [p]
    if not p.is_absolute():
        candidates.append(REPO_ROOT / p)
        candidates.append(SAMPLES_DIR / f"{p.name}.geojson")
    for c in candidates:
        if c.is_file():
            return c
    samples = ", ".join(sorted(q.stem for q in SAMPLES_DIR.glob("*.geojson"))) or "none"
    raise SiteNotFoundError(
        f"Site file {str(site)!r} not found (also looked in {str(REPO_ROOT)!r}). Give a path to "
        f"a .geojson or .osm file, or a sample name ({samples})."
    )


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def quiet_viser() -> Iterator[None]:
    """Silence viser's banner and "Server stopped" lines (printed with rich, which in a
    notebook writes to the cell output rather than to stdout)."""
    import rich

    console = rich.get_console()
    was = console.quiet
    console.quiet = True
    try:
        yield
    finally:
        console.quiet = was


def _shutdown(app: App, server: viser.ViserServer) -> None:
    """Stop the app's background planning and the server (idempotent; also at exit)."""
    with contextlib.suppress(Exception):
        app.close()
    with contextlib.suppress(Exception), quiet_viser():
        server.stop()


class Workbench:
    """The live workbench for one site, served in the background and shown in notebooks.

    Parameters
    ----------
    site : str, Path or Site
        A site file (GeoJSON / OSM XML; see :func:`resolve_site_path`) or a loaded site.
    params : PlanParameters, optional
        Initial planning parameters (default: the paper's).
    bbox : (minlon, minlat, maxlon, maxlat), optional
        WGS84 boundary for an OSM file.
    boundary : path, optional
        GeoJSON file with the boundary polygon.
    crs : str, optional
        Metric CRS (default: the UTM zone of the site).
    host : str
        Address to bind, default ``127.0.0.1`` (this machine only).
    port : int
        HTTP port; 0 (default) picks a free one. Read the result from :attr:`url`.
    time_limit_s : float
        Network solver time limit per plan, seconds.
    backend : {"process", "thread"}
        Where plans are computed (:class:`workbench.app.AppOptions`).
    wait : bool
        Block until the first plan is drawn (default ``True``).
    timeout_s : float
        Longest wait for a plan, seconds (here and in :meth:`set_params`).

    Raises
    ------
    SiteNotFoundError, SiteFileError, ParameterError
        The site cannot be read, or the parameters are invalid.
    SolverError
        With ``wait``: the first plan did not arrive within ``timeout_s`` (the server is
        stopped again).
    """

    def __init__(
        self,
        site: str | Path | Site = "campus",
        *,
        params: PlanParameters | None = None,
        bbox: tuple[float, float, float, float] | None = None,
        boundary: str | Path | None = None,
        crs: str | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        time_limit_s: float = 20.0,
        backend: str = "process",
        wait: bool = True,
        timeout_s: float = 120.0,
    ) -> None:
        if isinstance(site, Site):
            loaded = site
        else:
            loaded = load_site(resolve_site_path(site), bbox=bbox, boundary=boundary, crs=crs)
        if not time_limit_s > 0:
            raise ParameterError(f"time_limit_s must be > 0 s, got {time_limit_s}.")
        self.timeout_s = float(timeout_s)
        self._host = host
        with quiet_viser():
            server = viser.ViserServer(host=host, port=port or _free_port(host), verbose=False)
        try:
            app = build_app(
                server,
                loaded,
                params=params,
                options=AppOptions(backend=backend, time_limit_s=float(time_limit_s)),
            )
        except BaseException:
            server.stop()
            raise
        self._server = server
        self._app = app
        # Runs on close(), when the object is collected, or at interpreter (kernel) exit.
        self._finalizer = weakref.finalize(self, _shutdown, app, server)
        if wait:
            try:
                self.wait()
            except SolverError:
                self.close()  # the caller gets no object to close: do not leave a server behind
                raise SolverError(
                    f"The first plan of {loaded.name!r} did not arrive within {self.timeout_s:.0f}"
                    " s; pass a larger timeout_s, a smaller time_limit_s, or wait=False."
                ) from None

    # ---- the running app -----------------------------------------------------------------

    @property
    def app(self) -> App:
        """The :class:`~workbench.app.App` (every GUI handle and the full state)."""
        return self._app

    @property
    def server(self) -> viser.ViserServer:
        """The viser server the app runs on."""
        return self._server

    @property
    def url(self) -> str:
        """The app's address, e.g. ``http://127.0.0.1:8123``."""
        shown = "127.0.0.1" if self._host in ("0.0.0.0", "::") else self._host
        return f"http://{shown}:{self._server.get_port()}"

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run (the server is stopped)."""
        return not self._finalizer.alive

    @property
    def site(self) -> Site:
        """The site being planned."""
        return self._app.site

    def close(self) -> None:
        """Stop background planning and the server (safe to call twice)."""
        self._finalizer()

    def _check_open(self) -> None:
        if self.closed:
            raise SolverError(
                f"This workbench ({self._app.site.name}) is closed: its server and planner are "
                "stopped. Create a new Workbench."
            )

    def __repr__(self) -> str:
        state = "closed" if self.closed else self.url
        return f"<Workbench {self._app.site.name!r} at {state}>"

    # ---- showing it ----------------------------------------------------------------------

    def iframe_html(self, *, height: int = 640) -> str:
        """The ``<iframe>`` element that embeds the live app (``height`` in CSS pixels)."""
        return (
            f'<iframe src="{html.escape(self.url, quote=True)}" width="100%" '
            f'height="{int(height)}" style="border:1px solid #ccc" '
            f'title="scan-planning workbench"></iframe>'
        )

    def _repr_html_(self) -> str:
        if self.closed:
            return f"<p>Workbench {html.escape(self._app.site.name)}: closed.</p>"
        return self.iframe_html()

    def show(self, *, height: int = 640) -> None:
        """Show the live app inline in the notebook (outside IPython: print its URL)."""
        if self.closed:
            print(f"This workbench ({self._app.site.name}) is closed; create a new Workbench.")
            return
        try:
            from IPython import get_ipython
            from IPython.display import IFrame, display
        except ImportError:
            get_ipython = None  # type: ignore[assignment]
        if get_ipython is None or get_ipython() is None:
            print(f"workbench: open {self.url}")
            return
        display(IFrame(self.url, width="100%", height=int(height)))

    def save_html(self, path: str | Path) -> Path:
        """Write the scene as drawn now as one self-contained HTML file (viser's serializer).

        The file opens in any browser without Python or a server: the 3D view only, without
        the GUI panel. Returns the path written.
        """
        out = Path(path)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(self._server.scene.as_html(), encoding="utf-8")
        except OSError as exc:
            raise SiteFileError(f"Cannot write {str(out)!r}: {exc}.") from None
        return out

    # ---- reading and changing the plan from code -----------------------------------------

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until the newest plan request has been drawn.

        Raises
        ------
        SolverError
            Still planning after ``timeout_s`` (default :attr:`timeout_s`) seconds.
        """
        limit = self.timeout_s if timeout_s is None else float(timeout_s)
        self._check_open()
        if not self._app.wait_idle(limit):
            raise SolverError(
                f"Still planning after {limit:.0f} s; call wait() again, or lower the time limit."
            )

    @property
    def params(self) -> PlanParameters:
        """The parameters the controls show (and the newest plan request used).

        Assigning a :class:`~planner.params.PlanParameters` is :meth:`set_params` with all of
        its fields (it waits for the plan and raises the same errors).
        """
        return self._app.params

    @params.setter
    def params(self, params: PlanParameters) -> None:
        if not isinstance(params, PlanParameters):
            raise ParameterError(
                f"params must be a PlanParameters, got {type(params).__name__}; to change a few "
                "values use set_params(name=value, ...)."
            )
        self.set_params(**params.to_json())

    @property
    def plan(self) -> dict[str, Any] | None:
        """The plan as shown (plan format), ``None`` while there is none.

        After edits (drag, :attr:`standpoints`) this is the checked edited set with its route,
        with ``solver.status = "given"``, exactly what the GUI's "Download plan.json" gives.
        """
        try:
            return self._app.current_plan()
        except ParameterError:
            return None

    @property
    def last_error(self) -> str | None:
        """The message of the last failed or infeasible plan request (``None`` after a plan)."""
        return self._app.last_error

    def set_params(self, *, wait: bool = True, **changes: Any) -> dict[str, Any] | None:
        """Change planning parameters as a user would with the controls, and re-plan.

        The controls move to the new values, the plan is recomputed in the background and
        drawn; this call waits for it (:attr:`timeout_s`) unless ``wait=False``: then it
        returns at once, every better plan of the running search is drawn as it is found
        (:attr:`solving` reports it) and :meth:`stop` ends the search keeping the best.

        Parameters
        ----------
        wait : bool
            Wait for the plan (default) or return at once (``None``).
        **changes
            Fields of :class:`~planner.params.PlanParameters` (``min_overlap_m=40``,
            ``connectivity=False``, ...) and/or ``time_limit_s``.

        Returns
        -------
        dict or None
            The new plan (:attr:`plan`); ``None`` with ``wait=False``.

        Raises
        ------
        ParameterError
            Unknown name or invalid value (nothing is changed).
        InfeasibleError
            The planner found no plan for these parameters; the previous plan stays drawn and
            the message says what is possible (e.g. the largest connectable overlap).
        SolverError
            Still planning after :attr:`timeout_s`.
        """
        self._check_open()
        app, g = self._app, self._app.gui
        limit = changes.pop("time_limit_s", None)
        try:
            target = self.params.replace(**changes)
        except TypeError:
            known = ", ".join([*PlanParameters.__dataclass_fields__, "time_limit_s"])
            raise ParameterError(
                f"Unknown parameter in {sorted(changes)}; known: {known}."
            ) from None
        if limit is not None:
            if isinstance(limit, bool) or not isinstance(limit, int | float) or not limit > 0:
                raise ParameterError(f"time_limit_s must be a number > 0 s, got {limit!r}.")
            g.time_limit.value = float(limit)
        if target == app.plan_params and limit is None and app.last_error is None:
            return self.plan  # this plan is already drawn
        _move_controls(app, target)
        # App forwards only attribute reads to its session (an assignment would stay on the
        # App): hand the session the full target, including fields that have no control
        app.session.sync_controls(target)
        app.request_plan()
        if not wait:
            return None
        return self._finished(target)

    def _finished(
        self, target: PlanParameters, timeout_s: float | None = None
    ) -> dict[str, Any] | None:
        self.wait(timeout_s)
        app = self._app
        if app.plan_params != target or app.last_error is not None:
            raise InfeasibleError(app.last_error or "The planner returned no plan.")
        return self.plan

    @property
    def solving(self) -> dict[str, Any] | None:
        """While a network search runs and has drawn a plan: its newest report, ``{"stage",
        "seconds", "standpoints", "bound", "gap"}`` (the "Improving…" line of the panel);
        ``None`` otherwise."""
        r = self._app.provisional
        if r is None:
            return None
        return {
            "stage": r.stage,
            "seconds": float(r.seconds),
            "standpoints": None if r.objective is None else int(r.objective),
            "bound": float(r.bound),
            "gap": None if r.gap is None else float(r.gap),
        }

    def stop(self, timeout_s: float | None = None) -> dict[str, Any] | None:
        """**Stop and keep best**: end the running network search, wait for the plan it
        keeps (a complete connected plan with its proven bound, ``solver.status`` "feasible"
        unless it was already proven) and return it; with nothing running, the plan shown.

        Raises
        ------
        SolverError
            The kept plan was not drawn within ``timeout_s`` (default :attr:`timeout_s`).
        """
        self._check_open()
        if not self._app.session.stop_solve():
            self.wait(timeout_s)
            return self.plan
        return self._finished(self.params, timeout_s)

    @property
    def standpoints(self) -> NDArray[np.float64]:
        """The standpoints shown, ``(k, 2)`` in the site CRS (metres); a copy.

        Assign a ``(k, 2)`` array to replace them (as "Load standpoints" does): coverage,
        overlap edges and the route are recomputed and drawn.
        """
        return np.array(self._app.standpoints.xy, dtype=float, copy=True).reshape(-1, 2)

    @standpoints.setter
    def standpoints(self, xy: Any) -> None:
        self.set_standpoints(xy)

    @property
    def pinned(self) -> NDArray[np.bool_]:
        """Which standpoints are pinned (kept by "re-optimise"), shape ``(k,)``; a copy."""
        return np.array(self._app.standpoints.pinned, dtype=bool, copy=True)

    def set_standpoints(self, xy: Any, *, pinned: Any = None) -> dict[str, Any] | None:
        """Replace the standpoints (site CRS, metres) and return the checked plan.

        Raises
        ------
        ParameterError
            ``xy`` is not a finite ``(k, 2)`` array, or ``pinned`` has the wrong length.
        SolverError
            The workbench is closed.
        """
        self._check_open()
        try:
            q = np.asarray(xy, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError("standpoints must be a (k, 2) array of x, y in metres.") from None
        if q.ndim != 2 or q.shape[1] != 2 or not np.isfinite(q).all():
            raise ParameterError(
                f"standpoints must be a finite (k, 2) array of x, y in the site CRS (metres), "
                f"got shape {q.shape}."
            )
        pin = None if pinned is None else np.asarray(pinned, dtype=bool).reshape(-1)
        self._app.set_standpoints(q, pinned=pin)
        return self.plan


def _move_controls(app: App, target: PlanParameters) -> None:
    """Set the GUI controls to ``target``, one at a time, in an order that keeps every
    intermediate state valid (e.g. raise ``max_range_m`` before ``min_range_m``), so the app's
    own callbacks never see an invalid combination."""
    g = app.gui
    handles: dict[str, Any] = {n: g.params[n] for n in NUMERIC_PARAMETERS if n in g.params}
    handles["connectivity"] = g.connectivity
    handles["closed_route"] = g.closed_route
    todo = {n: getattr(target, n) for n, h in handles.items() if h.value != getattr(target, n)}
    while todo:
        current = {n: h.value for n, h in handles.items()}
        for name, value in todo.items():
            trial = {**current, name: value}
            try:
                PlanParameters(**{k: v for k, v in trial.items()})
            except ParameterError:
                continue
            break
        else:  # no single step is valid (cannot happen for two-sided bounds); set all anyway
            name, value = next(iter(todo.items()))
        h = handles[name]
        if name in NUMERIC_PARAMETERS:
            h.min = min(float(h.min), float(value))
            h.max = max(float(h.max), float(value))
        h.value = value
        del todo[name]
