"""On-disk cache of tile results, keyed by a content hash of the tile's input and the code.

The key is the SHA-256 of every array of the :class:`~planner.district.task.TileInput` that
the result depends on (sub-site walls with target flags, occluders, candidate positions and
reachability), the parameters, the solver options, and :func:`code_version` (a hash of the
source of the modules a tile runs through). A re-run after a parameter or site change
recomputes only the tiles whose input changed; a code change invalidates everything.

Entries are pickles written atomically (temporary file + rename), one per tile, in
``cache_dir`` (default :func:`default_cache_dir`: ``$SCANPLAN_CACHE`` or
``~/.cache/scanplan/tiles``). Only load a cache directory you wrote yourself: unpickling runs
code.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import pickle
from pathlib import Path

import numpy as np

from planner.district.task import TileInput, TileResult
from planner.errors import ParameterError

#: Modules (relative to the ``planner`` package) whose source enters the code version.
CODE_MODULES = (
    "params.py",
    "site/walls.py",
    "coverage/visibility.py",
    "coverage/pieces.py",
    "coverage/overlap.py",
    "coverage/registrability.py",
    "network",
    "district/task.py",
    "district/bound.py",
    "district/edges.py",
)


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """Hex SHA-256 (16 digits) over the source of :data:`CODE_MODULES`."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for name in CODE_MODULES:
        path = root / name
        files = sorted(path.glob("*.py")) if path.is_dir() else [path]
        for f in files:
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def default_cache_dir() -> Path:
    """``$SCANPLAN_CACHE`` if set, else ``~/.cache/scanplan/tiles``."""
    env = os.environ.get("SCANPLAN_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "scanplan" / "tiles"


def tile_key(inp: TileInput) -> str:
    """Content hash (hex, 32 digits) of a tile input and the code version."""
    h = hashlib.sha256()
    w, o = inp.site.walls, inp.site.occluders
    for a in (w.start, w.end, w.normal, w.target, o.start, o.end, inp.cand_xy, inp.cand_reachable):
        arr = np.ascontiguousarray(a)
        h.update(str(arr.dtype).encode() + str(arr.shape).encode())
        h.update(arr.tobytes())
    h.update(inp.wall_ids.astype(np.int64).tobytes())
    meta = {
        "params": inp.params.to_json(),
        "time_limit_s": inp.time_limit_s,
        "seed": inp.seed,
        "connectivity_model": inp.connectivity_model,
        "code": code_version(),
    }
    h.update(json.dumps(meta, sort_keys=True).encode())
    return h.hexdigest()[:32]


class TileCache:
    """A directory of tile results (``<key>.pkl``); ``None`` directory disables caching."""

    def __init__(self, directory: str | Path | None) -> None:
        self.directory = None if directory is None else Path(directory)
        if self.directory is not None:
            try:
                self.directory.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ParameterError(
                    f"Cannot create the tile cache directory {str(self.directory)!r}: {exc}. "
                    "Give another --cache-dir or --no-cache."
                ) from None

    def load(self, key: str) -> TileResult | None:
        """The cached result for ``key``, or ``None`` (missing or unreadable entry)."""
        if self.directory is None:
            return None
        path = self.directory / f"{key}.pkl"
        try:
            with path.open("rb") as f:
                res = pickle.load(f)
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError, TypeError):
            return None
        return res if isinstance(res, TileResult) else None

    def store(self, key: str, result: TileResult) -> None:
        """Write ``result`` atomically (silently skipped when the directory is not writable)."""
        if self.directory is None:
            return
        path = self.directory / f"{key}.pkl"
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        try:
            with tmp.open("wb") as f:
                pickle.dump(result, f, protocol=pickle.HIGHEST_PROTOCOL)
            tmp.replace(path)
        except OSError:
            tmp.unlink(missing_ok=True)
