"""Generate the ``.ipynb`` notebooks from their jupytext sources (``make notebooks``).

The source of truth of every notebook is the jupytext *percent* script ``NN_name.py`` next to
this file (plain Python: ``# %%`` starts a code cell, ``# %% [markdown]`` a Markdown cell; open
it in JupyterLab with jupytext, or in any editor). This script writes ``NN_name.ipynb`` from it
without outputs, with stable cell ids and the ``python3`` kernel, so regenerating an unchanged
source gives a byte-identical file; ``tests/test_notebooks.py`` checks that the files are up to
date and executes every notebook top to bottom.

Run: ``.venv/bin/python notebooks/build_notebooks.py`` (prints which files changed).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jupytext
import nbformat
from nbformat import NotebookNode

HERE = Path(__file__).resolve().parent
#: Kernel every notebook asks for (the venv's ipykernel).
KERNELSPEC = {"name": "python3", "display_name": "Python 3 (ipykernel)", "language": "python"}


def sources() -> list[Path]:
    """The notebook sources: ``NN_*.py`` in this folder, in order."""
    return sorted(p for p in HERE.glob("[0-9][0-9]_*.py"))


def build(source: Path) -> NotebookNode:
    """The notebook of one percent-format source: no outputs, ids ``nbNN-CC``."""
    nb = jupytext.read(source, fmt="py:percent")
    out = nbformat.v4.new_notebook()
    out.metadata["kernelspec"] = dict(KERNELSPEC)
    out.metadata["language_info"] = {"name": "python"}
    prefix = source.stem.split("_")[0]
    for i, cell in enumerate(nb.cells):
        make = (
            nbformat.v4.new_code_cell if cell.cell_type == "code" else nbformat.v4.new_markdown_cell
        )
        new = make(cell.source)
        new["id"] = f"nb{prefix}-{i:02d}"
        out.cells.append(new)
    nbformat.validate(out)
    return out


def render(nb: NotebookNode) -> str:
    """The exact text written to disk for a notebook."""
    return nbformat.writes(nb) + "\n"


def build_all() -> dict[str, str]:
    """Every notebook's file text, keyed by file name (``"01_art_gallery_visibility.ipynb"``)."""
    return {f"{src.stem}.ipynb": render(build(src)) for src in sources()}


def main() -> int:
    """Write every notebook next to its source; print which ones changed."""
    for name, text in build_all().items():
        path = HERE / name
        old = path.read_text(encoding="utf-8") if path.exists() else None
        if old != text:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {name}")
        else:
            print(f"{name} unchanged")
    return 0


if __name__ == "__main__":
    sys.exit(main())
