"""The teaching notebooks: up to date with their generator, clean, and running top to bottom.

Execution uses nbclient with the ``python3`` kernel, which must be this interpreter (the
project's venv): the kernelspec is checked and, if it would start another interpreter, a
temporary ``python3`` kernelspec for ``sys.executable`` is put first on ``JUPYTER_PATH`` (the
venv itself is not modified). Every notebook also asserts its own teaching claims, so a change in
the library that breaks a claim fails here. Deselect with ``-m "not notebooks"``.
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
EXPECTED = (
    "01_art_gallery_visibility.ipynb",
    "02_set_cover.ipynb",
    "03_connectivity.ipynb",
    "04_route_tsp.ipynb",
)
#: Per-cell limit handed to nbclient, seconds.
CELL_TIMEOUT_S = 300
#: A notebook must run in < 30 s on 2 idle cores; this budget allows for a loaded machine.
NOTEBOOK_BUDGET_S = 90.0


def _generator() -> ModuleType:
    spec = importlib.util.spec_from_file_location("make_notebooks", NOTEBOOKS / "make_notebooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _starts_this_python(argv: list[str]) -> bool:
    """Whether a kernelspec's argv launches ``sys.executable`` (jupyter_client replaces a bare
    ``python`` / ``python3`` / ``python3.X`` with it)."""
    if not argv:
        return False
    major, minor = sys.version_info[:2]
    if argv[0] in {"python", f"python{major}", f"python{major}.{minor}"}:
        return True
    return Path(argv[0]).absolute() == Path(sys.executable).absolute()


@pytest.fixture(scope="module")
def python3_kernel(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """Make the ``python3`` kernelspec start this interpreter; yields its ``sys.prefix``."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    with pytest.MonkeyPatch.context() as mp:
        try:
            argv = list(KernelSpecManager().get_kernel_spec("python3").argv)
        except NoSuchKernel:
            argv = []
        if not _starts_this_python(argv):
            base = tmp_path_factory.mktemp("jupyter")
            kdir = base / "kernels" / "python3"
            kdir.mkdir(parents=True)
            spec = {
                "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                "display_name": "Python 3 (test interpreter)",
                "language": "python",
            }
            (kdir / "kernel.json").write_text(json.dumps(spec), encoding="utf-8")
            mp.setenv("JUPYTER_PATH", str(base))  # highest priority in jupyter_core
        yield sys.prefix


def test_the_four_notebooks_exist_and_are_listed() -> None:
    found = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    assert found == list(EXPECTED)
    readme = (NOTEBOOKS / "README.md").read_text(encoding="utf-8")
    for name in EXPECTED:
        assert name in readme, f"notebooks/README.md does not list {name}"


def test_notebooks_are_generated_and_committed_without_outputs() -> None:
    gen = _generator()
    built = gen.build_all()
    assert sorted(built) == list(EXPECTED)
    for name, nb in built.items():
        on_disk = (NOTEBOOKS / name).read_text(encoding="utf-8")
        assert on_disk == gen.render(nb), (
            f"{name} differs from notebooks/make_notebooks.py: run "
            "`.venv/bin/python notebooks/make_notebooks.py`"
        )
        stored = nbformat.reads(on_disk, as_version=4)
        nbformat.validate(stored)
        assert stored.metadata.kernelspec.name == "python3"
        assert 10 <= len(stored.cells) <= 20, f"{name}: {len(stored.cells)} cells"
        for cell in stored.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, name


@pytest.mark.notebooks
@pytest.mark.parametrize("name", EXPECTED)
def test_notebook_runs_top_to_bottom(name: str, python3_kernel: str) -> None:
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell("import sys\nprint(sys.prefix)"))
    client = nbclient.NotebookClient(
        nb,
        kernel_name="python3",
        timeout=CELL_TIMEOUT_S,
        resources={"metadata": {"path": str(NOTEBOOKS)}},
    )
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell
    seconds = time.perf_counter() - t0

    prefix = "".join(o.get("text", "") for o in nb.cells[-1].outputs if o.output_type == "stream")
    assert prefix.strip() == python3_kernel, "the notebook kernel is not this venv's python"
    images = sum(
        "image/png" in o.get("data", {})
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.outputs
    )
    assert images >= 3, f"{name} drew only {images} figures"
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"
    ]
    assert not errors
    assert seconds < NOTEBOOK_BUDGET_S, f"{name} took {seconds:.1f} s"
