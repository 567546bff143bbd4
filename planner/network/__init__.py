"""Stage 3 — the optimal standpoint network (set cover + registrability + connectivity).

:mod:`~planner.network.problem` (the frozen cover problem),
:mod:`~planner.network.connectivity` (feasibility, largest connectable overlap),
:mod:`~planner.network.presolve` (exact reductions), :mod:`~planner.network.greedy`
(warm starts and baselines), :mod:`~planner.network.moves` (exchange moves),
:mod:`~planner.network.swaps` (weighted swap search),
:mod:`~planner.network.lns` (large-neighbourhood search), :mod:`~planner.network.lns_worker`
(that search in a second process), :mod:`~planner.network.kcover` (exact search for a connected
cover of at most k standpoints), :mod:`~planner.network.milp` (the MILP and its solve).
"""
