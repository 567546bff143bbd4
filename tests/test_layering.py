"""Layering: the dependencies between the package's layers point one way.

* importing ``planner`` and ``planner.pipeline`` (a fresh interpreter) loads no 3D or GUI
  library (open3d, trimesh, viser), no rehearsal stage and no command-line code;
* no module under ``planner/`` imports ``workbench`` (the GUI imports the library, never the
  reverse);
* only ``planner/__main__.py`` and ``planner/cli/`` itself import ``planner.cli``.

The last two are static scans of every ``import`` statement in the sources (including imports
inside functions, which a runtime check would miss).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLANNER = ROOT / "planner"

#: Top-level packages / package prefixes the core pipeline must not load.
FORBIDDEN_AT_IMPORT = (
    "open3d",
    "trimesh",
    "viser",
    "workbench",
    "planner.cli",
    "planner.rehearsal",
)


def _loaded_after_import(*modules: str) -> list[str]:
    code = (
        "import json, sys\n"
        + "".join(f"import {m}\n" for m in modules)
        + "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _matches(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


@pytest.mark.parametrize("modules", [("planner",), ("planner", "planner.pipeline")])
def test_the_pipeline_loads_no_3d_gui_or_cli_code(modules: tuple[str, ...]) -> None:
    loaded = _loaded_after_import(*modules)
    assert "planner" in loaded  # the probe really ran in the worktree's package
    bad = [m for m in loaded if _matches(m, FORBIDDEN_AT_IMPORT)]
    assert bad == [], f"importing {', '.join(modules)} loads {bad}"


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every module an ``import`` / ``from ... import`` statement in ``path`` names."""
    return _imports_of(path.read_text(encoding="utf-8"), path.relative_to(ROOT))


def _imports_of(text: str, relpath: Path) -> list[tuple[int, str]]:
    """(line, module) for every import in ``text``, a module at ``relpath`` in the repository.

    ``from a import b`` yields both ``a`` and ``a.b`` (``b`` may be a submodule); relative
    imports are resolved against ``relpath``.
    """
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = ".".join(relpath.with_suffix("").parts[: -node.level])
                mod = f"{base}.{mod}" if mod else base
            found.append((node.lineno, mod))
            found += [(node.lineno, f"{mod}.{alias.name}") for alias in node.names]
    return found


def _sources() -> list[Path]:
    files = sorted(PLANNER.rglob("*.py"))
    assert len(files) > 30  # the scan sees the package
    return files


def test_the_library_never_imports_the_workbench() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {mod}"
        for p in _sources()
        for line, mod in _imports(p)
        if _matches(mod, ("workbench",))
    ]
    assert bad == []


def test_only_the_entry_point_imports_the_cli() -> None:
    cli = PLANNER / "cli"
    bad = [
        f"{p.relative_to(ROOT)}:{line} imports {mod}"
        for p in _sources()
        if p != PLANNER / "__main__.py" and cli not in p.parents
        for line, mod in _imports(p)
        if _matches(mod, ("planner.cli",))
    ]
    assert bad == []


def test_the_scan_would_catch_a_violation() -> None:
    # Imports inside functions, `from planner import cli` and relative imports are all seen.
    text = "def f():\n    import workbench.app\nfrom planner import cli\nfrom ..cli import main\n"
    mods = {m for _, m in _imports_of(text, Path("planner/coverage/probe.py"))}
    assert {"workbench.app", "planner.cli", "planner.cli.main"} <= mods
    assert _matches("workbench.app", ("workbench",))
    assert not _matches("workbenches", ("workbench",))
