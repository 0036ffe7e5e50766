"""The notebooks in notebooks/ execute headless on this interpreter, check their headline numbers in
``assert`` cells (a number that moves fails the run, not only a cell that raises), and are committed
without outputs.

Each notebook that executes cleanly is also written, with its outputs, to the notebook cache
(``FLEXOPT_NOTEBOOK_CACHE``, default ``docs/_notebooks/``, git-ignored), from which the docs build
renders the examples (``docs/_ext/flexopt_docs.py``; it falls back to the committed notebook)."""

from __future__ import annotations

import ast
import json
import os
import sys
import time
from pathlib import Path

import pytest

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
#: per-cell timeout [s]; each notebook runs in a few seconds to ~40 s
CELL_TIMEOUT = 240
KERNEL_NAME = "flexopt-test-python"
#: where executed notebooks are left for the docs build (same variable and default as docs/_ext/flexopt_docs.py)
CACHE_DIR = Path(os.environ.get("FLEXOPT_NOTEBOOK_CACHE") or Path(__file__).resolve().parents[1] / "docs" / "_notebooks")


def test_notebooks_exist():
    names = {p.stem for p in NOTEBOOKS}
    assert len(names) >= 6, names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_without_outputs(path):
    nb = json.loads(path.read_text())
    assert nb["nbformat"] == 4
    for k, cell in enumerate(nb["cells"]):
        if cell["cell_type"] == "code":
            assert cell.get("outputs") == [], f"cell {k} has outputs"
            assert cell.get("execution_count") is None, f"cell {k} has an execution count"


def _asserts(source: str) -> int:
    """Number of ``assert`` statements in a code cell (IPython magics and shell lines dropped)."""
    lines = [ln for ln in source.splitlines() if not ln.lstrip().startswith(("%", "!"))]
    return sum(isinstance(node, ast.Assert) for node in ast.walk(ast.parse("\n".join(lines))))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_every_notebook_checks_a_headline_number(path):
    """At least one cell asserts on a number the notebook computes (executed by test_notebook_executes)."""
    nb = json.loads(path.read_text())
    n = sum(_asserts("".join(c["source"])) for c in nb["cells"] if c["cell_type"] == "code")
    assert n >= 1, f"{path.name} has no assert"


@pytest.fixture(scope="module")
def kernel_spec_dir(tmp_path_factory):
    """A kernelspec that runs *this* interpreter (the python3 spec on PATH may be another one)."""
    pytest.importorskip("ipykernel")
    d = tmp_path_factory.mktemp("kernels")
    spec = d / KERNEL_NAME
    spec.mkdir()
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "flexopt tests", "language": "python"}))
    return d


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes(path, kernel_spec_dir, monkeypatch, tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("PYTHONWARNINGS", "ignore::DeprecationWarning")
    ksm = KernelSpecManager(kernel_dirs=[str(kernel_spec_dir)])
    assert ksm.get_kernel_spec(KERNEL_NAME).argv[0] == sys.executable
    km = KernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=ksm)
    nb = nbformat.read(path, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell("import sys; print(sys.executable)"))  # which interpreter ran it
    client = nbclient.NotebookClient(nb, km=km, kernel_name=KERNEL_NAME, timeout=CELL_TIMEOUT,
                                     resources={"metadata": {"path": str(tmp_path)}})
    t0 = time.perf_counter()
    try:
        client.execute()
    finally:
        if km.has_kernel:  # a km passed in is not shut down by nbclient
            km.shutdown_kernel(now=True)
    elapsed = time.perf_counter() - t0
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert not [o for c in code for o in c.get("outputs", []) if o.get("output_type") == "error"]
    printed = "".join(o.get("text", "") for o in code[-1].outputs if o.get("output_type") == "stream").strip()
    assert os.path.realpath(printed) == os.path.realpath(sys.executable)
    print(f"{path.name}: {elapsed:.1f} s")
    _write_cache(nbformat, nb, path.name)


def _write_cache(nbformat, nb, name: str) -> None:
    """Leave the executed notebook for the docs build (written whole, then renamed: a reader never
    sees half a file)."""
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    tmp = CACHE_DIR / f".{name}.{os.getpid()}.tmp"
    nbformat.write(nb, tmp)
    os.replace(tmp, CACHE_DIR / name)
