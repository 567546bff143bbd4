"""The workbench app: sessions, workers and uploads wired onto one viser server.

:func:`build_app` takes a running :class:`viser.ViserServer` and a site and returns an
:class:`App`. The app holds what all users share — the worker pool
(:class:`~workbench.runner.WorkerPool`, :attr:`AppOptions.workers` planner processes at most),
the upload guard (:mod:`workbench.upload_guard`), the loaded sample sites — and the
:class:`~workbench.session.Session` objects that hold each user's state:

* ``AppOptions(shared=False)`` (``python -m workbench``'s default): every browser tab gets its
  own session (site, parameters, plan, edits, inspect) when it connects, drawn with that tab's
  ``client.gui`` / ``client.scene``; closing the tab closes the session (its running job is
  stopped and its worker given back);
* ``AppOptions(shared=True)`` (the library default, ``python -m workbench --shared``, notebooks):
  one session on the server's GUI and scene, which every tab sees and drives.

For code (tests, notebooks), :attr:`App.session` is the shared session (or the only tab's), and
attribute reads the app does not answer itself go to it, so ``app.plan``, ``app.request_plan``,
``app.load_upload`` ... work as on the session.
"""

from __future__ import annotations

import contextlib
import itertools
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser

from planner.errors import ParameterError, SiteGeometryError
from planner.params import PlanParameters
from planner.site.model import Site, load_site
from workbench.drag import GIZMO_SCALE_M
from workbench.gui import EXPORT_KINDS, metrics_markdown
from workbench.runner import DEFAULT_WORKERS, WorkerPool
from workbench.session import Session
from workbench.sites import READ_TIME_LIMIT_S, SAMPLES_DIR, UPLOAD_LIMIT_BYTES, parse_upload
from workbench.upload_guard import UploadGuard

__all__ = [
    "EXPORT_KINDS",
    "GIZMO_SCALE_M",
    "SAMPLES_DIR",
    "UPLOAD_LIMIT_BYTES",
    "App",
    "AppOptions",
    "build_app",
    "metrics_markdown",
    "parse_upload",
    "running_app",
]


@dataclass(frozen=True, slots=True)
class AppOptions:
    """Options of :func:`build_app`.

    Attributes
    ----------
    backend : {"process", "thread"}
        Where plans are computed (see :mod:`workbench.runner`). The process backend starts
        its workers with multiprocessing's ``spawn``: a *script* that builds an app must keep
        its top-level code under ``if __name__ == "__main__":`` (``python -m workbench``,
        notebooks and pytest need nothing).
    debounce_s : float
        Quiet time after the last parameter change before re-planning, seconds.
    time_limit_s : float
        Initial network solver time limit, seconds.
    upload_limit_bytes : int
        Largest site or standpoint upload accepted, bytes (refused before it is buffered).
    samples_dir : Path
        Folder of the sample sites offered in the site picker.
    plan_on_start : bool
        Plan the initial site right away (in every new session).
    shared : bool
        One session for everyone (True) or one per browser tab (False).
    workers : int
        Planner workers shared by all sessions (jobs running at once); default
        :data:`workbench.runner.DEFAULT_WORKERS` (2).
    read_time_limit_s : float
        Longest time reading an uploaded site file may take, seconds.
    """

    backend: str = "process"
    debounce_s: float = 0.25
    time_limit_s: float = 20.0
    upload_limit_bytes: int = UPLOAD_LIMIT_BYTES
    samples_dir: Path = SAMPLES_DIR
    plan_on_start: bool = True
    shared: bool = True
    workers: int = DEFAULT_WORKERS
    read_time_limit_s: float = READ_TIME_LIMIT_S

    def __post_init__(self) -> None:
        if not self.time_limit_s > 0:
            raise ParameterError(f"The time limit must be more than 0 s, got {self.time_limit_s}.")
        if not self.read_time_limit_s > 0:
            raise ParameterError(
                f"The reading time limit must be more than 0 s, got {self.read_time_limit_s}."
            )
        if not self.upload_limit_bytes > 0:
            raise ParameterError(
                f"The upload limit must be positive, got {self.upload_limit_bytes}."
            )


#: Attributes the app answers itself (never delegated to a session).
_OWN = frozenset(
    {"server", "options", "initial_site", "initial_params", "initial_plan", "pool", "guard"}
    | {"sessions"}
    | {"shared_session", "_lock", "_closed"}
)


class App:
    """The running workbench (build it with :func:`build_app`; see the module docstring).

    Attributes
    ----------
    server : viser.ViserServer
    options : AppOptions
    initial_site : Site
        The site new sessions open with.
    initial_params : PlanParameters or None
        Their parameters (``None``: the site's defaults).
    initial_plan : dict or None
        A plan file every new session opens instead of planning (``--plan``; a district plan
        opens in the district view, :mod:`workbench.district`).
    pool : WorkerPool
    guard : UploadGuard
    sessions : dict of int to Session
        Per-tab sessions by viser client id (empty in shared mode).
    shared_session : Session or None
        The one session of shared mode.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        site: Site,
        *,
        params: PlanParameters | None = None,
        options: AppOptions | None = None,
        plan: dict[str, Any] | None = None,
    ) -> None:
        bounds = np.asarray(site.boundary.bounds, float)
        if bounds.shape != (4,) or not np.isfinite(bounds).all():
            raise SiteGeometryError(
                f"The site {site.name!r} has no finite boundary (NaN or infinite coordinates): "
                "check the file."
            )
        self.server = server
        self.options = options or AppOptions()
        self.initial_site = site
        self.initial_params = params
        self.initial_plan = plan
        self._lock = threading.Lock()
        self._tokens = itertools.count(1)
        self._site_tokens: dict[int, tuple[Site, int]] = {}
        self._samples: dict[str, Site] = {}
        self.pool = WorkerPool(self.options.workers, backend=self.options.backend)
        self.guard = UploadGuard(server)
        self.sessions: dict[int, Session] = {}
        self.shared_session: Session | None = None
        self._closed = False
        if self.options.shared:
            self.shared_session = Session(
                self, server, site, params=params, plan_on_start=self.options.plan_on_start
            )
        else:
            from workbench import scene as sc

            eye, target = sc.camera_pose(site, sc.Frame.for_site(site))
            server.initial_camera.position = tuple(eye)
            server.initial_camera.look_at = tuple(target)
            server.gui.configure_theme(
                control_width="large", dark_mode=False, show_logo=False, show_share_button=False
            )
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ---- sessions ---------------------------------------------------------------------------

    def _on_connect(self, client: viser.ClientHandle) -> None:
        if self._closed:
            return
        if self.shared_session is not None:
            with contextlib.suppress(Exception):
                self.shared_session.set_camera()
            return
        session = Session(
            self,
            client,
            self.initial_site,
            params=self.initial_params,
            plan_on_start=self.options.plan_on_start,
        )
        with self._lock:
            if self._closed:
                session.close()
                return
            self.sessions[client.client_id] = session

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        self.guard.forget(client.client_id)
        if session is not None:
            session.close()

    @property
    def session(self) -> Session:
        """The shared session, or in per-tab mode the only tab's session."""
        shared = self.__dict__.get("shared_session")
        if shared is not None:
            return shared
        sessions = list(self.__dict__.get("sessions", {}).values())
        if len(sessions) == 1:
            return sessions[0]
        raise ParameterError(
            f"This app has one session per browser tab ({len(sessions)} open): pick one from "
            "app.sessions."
        )

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in _OWN:
            raise AttributeError(name)
        return getattr(self.session, name)

    # ---- shared resources -------------------------------------------------------------------

    def token_for(self, site: Site) -> int:
        """A number identifying ``site`` (the workers cache geometry per token)."""
        with self._lock:
            hit = self._site_tokens.get(id(site))
            if hit is not None and hit[0] is site:
                return hit[1]
            token = next(self._tokens)
            self._site_tokens[id(site)] = (site, token)
            if len(self._site_tokens) > 64:  # forget the oldest uploads
                for key in list(self._site_tokens)[:16]:
                    self._site_tokens.pop(key, None)
            return token

    def samples(self) -> list[str]:
        """Names of the sample sites offered."""
        d = Path(self.options.samples_dir)
        return sorted(p.stem for p in d.glob("*.geojson")) if d.is_dir() else []

    def sample(self, name: str) -> Site:
        """The sample site ``name`` (read once, shared by all sessions)."""
        with self._lock:
            site = self._samples.get(name)
        if site is None:
            site = load_site(Path(self.options.samples_dir) / f"{name}.geojson")
            with self._lock:
                site = self._samples.setdefault(name, site)
        return site

    def close(self) -> None:
        """Stop every session's background work and the workers (the server is the caller's)."""
        with self._lock:
            self._closed = True
            sessions = list(self.sessions.values())
            self.sessions.clear()
        if self.shared_session is not None:
            sessions.append(self.shared_session)
        for s in sessions:
            s.close()
        self.pool.close()


def build_app(
    server: viser.ViserServer,
    site: Site,
    *,
    params: PlanParameters | None = None,
    options: AppOptions | None = None,
    plan: dict[str, Any] | None = None,
) -> App:
    """Build the workbench on ``server`` for ``site`` (plans it at once unless told not to, or
    opens ``plan``, a plan dict as :func:`planner.plan.planfile.read_plan` returns)."""
    return App(server, site, params=params, options=options, plan=plan)


@contextlib.contextmanager
def running_app(
    site: Site,
    *,
    params: PlanParameters | None = None,
    options: AppOptions | None = None,
    host: str = "127.0.0.1",
    port: int = 0,
    plan: dict[str, Any] | None = None,
) -> Iterator[App]:
    """A server and app for tests and notebooks; both stopped on exit."""
    server = viser.ViserServer(host=host, port=port or _free_port(), verbose=False)
    try:
        app = build_app(server, site, params=params, options=options, plan=plan)
    except BaseException:
        server.stop()
        raise
    try:
        yield app
    finally:
        app.close()
        server.stop()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
