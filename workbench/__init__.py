"""The interactive scan-planning workbench (viser): ``python -m workbench [SITE]``.

* :mod:`workbench.app` — :func:`~workbench.app.build_app`: sessions (one per tab, or shared),
  the worker pool and the upload guard on one viser server;
* :mod:`workbench.session` — one user's state and controls (with :mod:`~workbench.editing`,
  :mod:`~workbench.draw`, :mod:`~workbench.area`, :mod:`~workbench.drag`);
* :mod:`workbench.gui` — the control panel layout, legend and metrics text;
* :mod:`workbench.edits`, :mod:`workbench.sites`, :mod:`workbench.messages` — no viser: the
  edited standpoints, sample sites and uploads, plain-language messages;
* :mod:`workbench.scene` — drawing the site, coloured walls, standpoints, graphs and route;
* :mod:`workbench.live` — fast wall colouring and overlap edges for live drag updates;
* :mod:`workbench.runner`, :mod:`workbench.jobs`, :mod:`workbench.workers` — background
  planning (debounce, cancel stale runs, newest wins) on a bounded worker pool;
* :mod:`workbench.upload_guard` — the upload size cap enforced before viser buffers a file;
* :mod:`workbench.inspect` — the point-cloud "inspect" panel (simulated/uploaded scans);
* :mod:`workbench.jupyter` — :class:`~workbench.jupyter.Workbench`, the live app in a notebook.

``planner`` never imports ``workbench``.
"""

from workbench.app import App, AppOptions, build_app, running_app
from workbench.jupyter import Workbench

__all__ = ["App", "AppOptions", "Workbench", "build_app", "running_app"]
