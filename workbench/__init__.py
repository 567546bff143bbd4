"""The interactive scan-planning workbench (viser): ``python -m workbench [SITE]``.

* :mod:`workbench.app` — :func:`~workbench.app.build_app` wires GUI, scene and planner;
* :mod:`workbench.scene` — drawing the site, coloured walls, standpoints, graphs and route;
* :mod:`workbench.live` — fast wall colouring and overlap edges for live drag updates;
* :mod:`workbench.runner` — background planning (debounce, cancel stale runs, newest wins);
* :mod:`workbench.inspect` — the point-cloud "inspect" panel (simulated/uploaded scans).

``planner`` never imports ``workbench``.
"""

from workbench.app import App, AppOptions, build_app, running_app

__all__ = ["App", "AppOptions", "build_app", "running_app"]
