"""Run tile tasks on ``dask.distributed``: a LocalCluster here, or an existing cluster.

Each tile is one task (:func:`planner.district.task.solve_tile`: geometry + MILP). Without a
scheduler address a :class:`distributed.LocalCluster` is started on this machine
(``n_workers`` processes, one thread each, so the numba kernels and the MILP of different tiles
run in parallel); with ``scheduler`` an existing cluster is used (its workers must be able to
import ``planner``). Dask re-runs a task whose worker dies (up to its ``allowed-failures``
setting, default 3), so killing a worker mid-run only costs that worker's tile.

Results are cached (:mod:`planner.district.cache`); only tiles without a cache entry are
submitted. Progress: one line per finished tile (and the dashboard link) through ``progress``.
"""

from __future__ import annotations

import importlib.util
import logging
import uuid
from collections.abc import Callable, Sequence

from planner.district.cache import TileCache, tile_key
from planner.district.task import TileInput, TileResult, solve_tile
from planner.errors import ParameterError

ProgressFn = Callable[[str, "float | None"], None]

#: Messages a Dask connection keeps after sending them (``distributed.admin.low-level-log-length``,
#: default 1000), set for the client and the LocalCluster started here. Each batched stream
#: (client -> scheduler, scheduler -> each worker) keeps its last that many batches under 1 MB
#: for debugging, and a batch holds the tasks it carries: with the default the driver kept the
#: inputs of the last 1 000 tile and seam-window tasks per worker (whole Helsinki, 1 worker: the
#: driver's RSS grew by ~17 MiB per window round, 472 -> 751 MiB); with 16 it keeps a few.
LOG_LENGTH = 16


def _quiet(message: str, fraction: float | None = None) -> None:
    return None


def start_client(scheduler: str | None, n_workers: int):  # -> (Client, LocalCluster | None)
    """A Dask client: on ``scheduler`` if given, else on a new LocalCluster of ``n_workers``."""
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set({"distributed.admin.low-level-log-length": LOG_LENGTH}):
        if scheduler:
            try:
                return Client(scheduler, timeout="20s"), None
            except (OSError, TimeoutError) as exc:
                raise ParameterError(
                    f"Cannot reach the Dask scheduler at {scheduler!r}: {exc}. Start one "
                    "with `dask scheduler` (and `dask worker ADDRESS`), or omit --scheduler to "
                    "use a local cluster."
                ) from None
        if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
            raise ParameterError(f"--workers must be a positive integer, got {n_workers!r}.")
        dashboard = ":0"  # a free port (several clusters may run on one machine)
        cluster = LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=dashboard,
            silence_logs=logging.ERROR,
        )
        return Client(cluster), cluster


def run_tiles(
    inputs: Sequence[TileInput],
    *,
    cache: TileCache,
    scheduler: str | None = None,
    n_workers: int = 2,
    progress: ProgressFn = _quiet,
    client=None,
    client_factory: Callable[[], object] | None = None,
) -> tuple[list[TileResult], dict[str, int]]:
    """Solve every tile (cache first, the rest on Dask); results in the order of ``inputs``.

    Parameters
    ----------
    inputs : sequence of TileInput
    cache : TileCache
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``).
    n_workers : int
        Workers of the LocalCluster started when neither ``scheduler`` nor ``client`` is given.
    client : distributed.Client, optional
        Use this client (tests, notebooks) instead of starting one.
    client_factory : callable, optional
        Called (only if some tile is not cached) to get the client; the caller closes it.

    Returns
    -------
    results : list of TileResult
    stats : dict
        ``cached`` (tiles read from the cache), ``computed`` (tiles run on Dask).
    """
    keys = [tile_key(inp) for inp in inputs]
    results: list[TileResult | None] = [cache.load(k) for k in keys]
    todo = [i for i, r in enumerate(results) if r is None]
    n = len(inputs)
    if n - len(todo):
        progress(f"{n - len(todo)} of {n} tiles from the cache", None)
    if todo:
        if client is None and client_factory is not None:
            client = client_factory()
        own = client is None
        cluster = None
        if own:
            client, cluster = start_client(scheduler, n_workers)
        try:
            _submit_and_collect(client, inputs, keys, todo, results, cache, progress)
        finally:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
    out = [r for r in results if r is not None]
    return out, {"cached": n - len(todo), "computed": len(todo)}


def _submit_and_collect(client, inputs, keys, todo, results, cache, progress) -> None:
    from distributed import as_completed

    link = getattr(client, "dashboard_link", None)
    if link and importlib.util.find_spec("bokeh") is None:
        link = f"{link} (needs bokeh on the scheduler)"
    progress(f"dask: {len(todo)} tiles on {client.scheduler.address}; dashboard {link or '-'}", 0.0)
    futs = [
        client.submit(solve_tile, inputs[i], key=f"scanplan-tile-{keys[i]}", pure=False)
        for i in todo
    ]
    index = {f.key: i for f, i in zip(futs, todo, strict=True)}
    pending = as_completed(futs)
    del futs  # the driver holds a tile's future only until its result is in
    for done, fut in enumerate(pending, start=1):
        i = index[fut.key]
        res = fut.result()
        fut.release()  # the worker may drop the result now (the driver keeps the compact one)
        results[i] = res
        cache.store(keys[i], res)
        progress(
            f"tile {res.tile_id}: {res.status}, {res.objective} standpoints (bound "
            f"{res.bound:.1f}, cover bound {res.cover_bound:.1f}), {res.n_candidates:,} candidates,"
            f" {res.seconds:.1f} s on {res.worker}",
            done / len(todo),
        )


class LazyClient:
    """A Dask client started on first use (``get``) and closed by ``close`` if started here."""

    def __init__(self, scheduler: str | None, n_workers: int, client=None) -> None:
        self.scheduler, self.n_workers = scheduler, n_workers
        self.client, self.cluster, self.own = client, None, client is None

    def get(self):
        if self.client is None:
            self.client, self.cluster = start_client(self.scheduler, self.n_workers)
        return self.client

    def close(self) -> None:
        if self.own and self.client is not None:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()
            self.client = self.cluster = None


def map_tasks(client, fn: Callable, inputs: Sequence, prefix: str) -> list:
    """Run ``fn`` on every input as Dask tasks; results in input order."""
    futs = [
        client.submit(fn, inp, key=f"{prefix}-{uuid.uuid4().hex}", pure=False) for inp in inputs
    ]
    out = client.gather(futs)
    for f in futs:
        f.release()
    return out
