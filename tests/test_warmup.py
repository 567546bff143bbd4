"""``make setup``'s warm-up leaves no numba kernel for a user's first plan to compile."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# A fresh process plans what a newcomer plans first (the sample sites, plain and connected, a
# large overlap matrix) and reports numba's cache misses of every planner kernel it ran.
FIRST_PLANS = """
import importlib, json, pkgutil
import numpy as np
from numba.core.registry import CPUDispatcher
import planner
from planner.coverage.overlap import _sparse_overlap
from planner.coverage.visibility import compute_visibility
from planner.params import PlanParameters
from planner.pipeline import make_plan
from planner.site.model import load_site

for name, params in (("square", PlanParameters(min_overlap_m=10.0)),
                     ("block", PlanParameters(connectivity=False))):
    make_plan(load_site(f"sample_sites/{name}.geojson"), params, time_limit_s=3.0)
site = load_site("sample_sites/square.geojson")
_sparse_overlap(compute_visibility(site, np.array([[20.0, -8.0]]), PlanParameters()), 0.0)
ran = {}
for m in pkgutil.walk_packages(planner.__path__, "planner."):
    if m.name.endswith("__main__"):
        continue
    for key, f in vars(importlib.import_module(m.name)).items():
        if isinstance(f, CPUDispatcher) and f.__module__ == m.name and f.signatures:
            ran[m.name + "." + key] = sum(f.stats.cache_misses.values())
print(json.dumps(ran))
"""


def _run(code: str, cache: Path) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=600, check=True)  # fmt: skip
    return out.stdout


def test_first_plans_after_the_warm_up_compile_nothing(tmp_path):
    _run("from planner.warmup import warm_up; warm_up()", tmp_path)
    ran = json.loads(_run(FIRST_PLANS, tmp_path).strip().splitlines()[-1])
    assert len(ran) >= 10  # the kernels of a plan ran (a silent no-op would pass otherwise)
    compiled = {k: n for k, n in ran.items() if n}
    assert not compiled, f"compiled on a first plan despite the warm-up: {compiled}"
