"""The interactive scan-planning workbench (viser): ``python -m workbench [SITE]``.

* :mod:`workbench.app` — :func:`~workbench.app.build_app` wires GUI, scene and planner;
* :mod:`workbench.scene` — drawing the site, coloured walls, standpoints, graphs and route;
* :mod:`workbench.live` — fast wall colouring and overlap edges for live drag updates;
* :mod:`workbench.runner` — background planning (debounce, cancel stale runs, newest wins);
* :mod:`workbench.inspect` — the point-cloud "inspect" panel (simulated/uploaded scans);
* :mod:`workbench.jupyter` — :class:`~workbench.jupyter.Workbench`, the live app in a notebook.

``planner`` never imports ``workbench``.
"""

from workbench.app import App, AppOptions, build_app, running_app
from workbench.jupyter import Workbench

__all__ = ["App", "AppOptions", "Workbench", "build_app", "running_app"]
