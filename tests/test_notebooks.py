"""The notebooks: up to date with their jupytext sources, clean, and running top to bottom; and
``workbench.Workbench`` in a Jupyter kernel serving a page that chromium loads.

Execution uses nbclient with the ``python3`` kernel, which must be this interpreter (the
project's venv): the kernelspec is checked and, if it would start another interpreter, a
temporary ``python3`` kernelspec for ``sys.executable`` is put first on ``JUPYTER_PATH`` (the
venv itself is not modified). Every notebook also asserts its own teaching claims, so a change in
the library that breaks a claim fails here. Deselect with ``-m "not notebooks"``.
"""

from __future__ import annotations

import importlib.util
import json
import re
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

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
    "05_what_if.ipynb",
    "06_inspect_registration.ipynb",
)
#: Per-cell limit handed to nbclient, seconds.
CELL_TIMEOUT_S = 300
#: Notebooks 1-4 must run in < 30 s on 2 idle cores; 5 (live workbench, five plans of the
#: campus) and 6 (ray casting and ICP of 0.7 M points) took 70 s and 50 s with the machine's
#: load at 6-8. These budgets allow for a loaded machine.
NOTEBOOK_BUDGET_S = {name: 90.0 for name in EXPECTED} | {
    "05_what_if.ipynb": 150.0,
    "06_inspect_registration.ipynb": 150.0,
}


def _generator() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "build_notebooks", NOTEBOOKS / "build_notebooks.py"
    )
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


def test_the_six_notebooks_exist_and_are_listed() -> None:
    found = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    assert found == list(EXPECTED)
    sources = sorted(p.name for p in NOTEBOOKS.glob("[0-9][0-9]_*.py"))
    assert sources == [n.replace(".ipynb", ".py") for n in EXPECTED]
    readme = (NOTEBOOKS / "README.md").read_text(encoding="utf-8")
    for name in EXPECTED:
        assert name.removesuffix(".ipynb") in readme, f"notebooks/README.md does not list {name}"


def test_sources_are_plain_jupytext_scripts_without_path_hacks() -> None:
    import jupytext

    for name in EXPECTED:
        src = NOTEBOOKS / name.replace(".ipynb", ".py")
        text = src.read_text(encoding="utf-8")
        assert "format_name: percent" in text, f"{src.name} is not a jupytext percent script"
        assert "sys.path" not in text, f"{src.name} edits sys.path"
        nb = jupytext.read(src, fmt="py:percent")
        code = [c.source for c in nb.cells if c.cell_type == "code"]
        assert "import nbplot" in code[0] or "from nbplot import" in code[0], src.name
    assert not (NOTEBOOKS / "make_notebooks.py").exists()


def test_notebooks_are_generated_and_committed_without_outputs() -> None:
    gen = _generator()
    built = gen.build_all()
    assert sorted(built) == list(EXPECTED)
    for name, text in built.items():
        on_disk = (NOTEBOOKS / name).read_text(encoding="utf-8")
        assert on_disk == text, (
            f"{name} differs from its source {name.replace('.ipynb', '.py')}: run "
            "`make notebooks` (or `.venv/bin/python notebooks/build_notebooks.py`)"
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
    assert seconds < NOTEBOOK_BUDGET_S[name], f"{name} took {seconds:.1f} s"


def _run_in_kernel(kc: Any, code: str, timeout: float = 300.0) -> list[dict[str, Any]]:
    """Execute ``code`` in the kernel; return its output messages' contents (raise on error)."""
    outputs: list[dict[str, Any]] = []

    def hook(msg: dict[str, Any]) -> None:
        if msg["msg_type"] in ("stream", "display_data", "execute_result", "error"):
            outputs.append({"type": msg["msg_type"], **msg["content"]})

    reply = kc.execute_interactive(code, output_hook=hook, timeout=timeout)
    if reply["content"]["status"] != "ok":
        raise AssertionError(f"kernel error: {reply['content'].get('evalue')} in {code!r}")
    return outputs


def _stdout(outputs: list[dict[str, Any]]) -> str:
    return "".join(o.get("text", "") for o in outputs if o["type"] == "stream")


@pytest.mark.e2e
@pytest.mark.notebooks
def test_workbench_in_a_kernel_serves_a_page_chromium_loads(python3_kernel: str) -> None:
    """`from workbench import Workbench; wb.show()` in a real kernel (started in notebooks/,
    as Jupyter would), the IFrame's page opened in chromium, the browser seen by the server."""
    from jupyter_client.manager import start_new_kernel

    from workbench.screenshot import CHROMIUM

    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (/usr/bin/chromium)")
    pytest.importorskip("playwright.sync_api")
    from workbench_fixtures import chromium

    km, kc = start_new_kernel(kernel_name="python3", cwd=str(NOTEBOOKS))
    try:
        shown = _run_in_kernel(
            kc,
            "from planner.params import PlanParameters\n"
            "from workbench import Workbench\n"
            "wb = Workbench('sample_sites/square.geojson', "
            "params=PlanParameters(min_overlap_m=10.0))\n"
            "wb.show()\n"
            "print(wb.url, len(wb.standpoints))",
        )
        url, n = _stdout(shown).split()[-2:]
        assert n == "3"  # the square at 10 m overlap
        html = "".join(o.get("data", {}).get("text/html", "") for o in shown)
        assert re.search(rf'<iframe[^>]+src="{re.escape(url)}/?"', html), html
        with chromium() as ctx:
            page = ctx.new_page()
            page.set_content(html)  # the notebook's output cell, as a browser shows it
            frame = page.frame_locator("iframe")
            frame.get_by_text("Scan-planning workbench").wait_for(timeout=90_000)
            end = time.monotonic() + 30
            clients = "0"
            while time.monotonic() < end and clients == "0":
                clients = _stdout(_run_in_kernel(kc, "print(len(wb.server.get_clients()))")).strip()
                time.sleep(0.3)
            assert clients != "0", "the server never saw the browser"
            # a change made from code reaches the page the browser shows
            _run_in_kernel(kc, "wb.set_params(connectivity=False)")
            frame.get_by_text(re.compile(r"\b2 standpoints")).first.wait_for(timeout=60_000)
        out = _stdout(_run_in_kernel(kc, "wb.close(); print(wb.closed)"))
        assert out.strip().endswith("True")
    finally:
        kc.stop_channels()
        km.shutdown_kernel(now=True)
