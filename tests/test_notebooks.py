"""The notebooks: stored without outputs, and every one runs top to bottom in a real kernel.

own_model.ipynb (the core on a unicycle) runs in the default suite; the scenario notebooks
solve Medusa missions (minutes of compiling on a small machine) and are marked slow.
"""
import glob
import os
import subprocess
import sys

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "notebooks")
ALL = sorted(os.path.basename(p) for p in glob.glob(os.path.join(NOTEBOOKS, "*.ipynb")))
FAST = {"own_model.ipynb"}
KERNEL = "python3"


def test_every_scenario_has_a_notebook():
    assert {"example1.ipynb", "example2.ipynb", "example3.ipynb", "example4.ipynb", "own_model.ipynb"} <= set(ALL)


@pytest.mark.parametrize("name", ALL)
def test_stored_without_outputs(name):
    nb = nbformat.read(os.path.join(NOTEBOOKS, name), as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{name}: a cell has outputs (clear them before committing)"
            assert cell.execution_count is None, f"{name}: a cell has an execution count"
    assert nb.metadata.get("kernelspec", {}).get("name") == KERNEL


def _ensure_kernelspec():
    """The ``python3`` kernel of this environment (the Makefile's dev target installs it)."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        subprocess.run([sys.executable, "-m", "ipykernel", "install", "--sys-prefix", "--name", KERNEL],
                       check=True, capture_output=True)


def _execute(name, timeout):
    _ensure_kernelspec()
    nb = nbformat.read(os.path.join(NOTEBOOKS, name), as_version=4)
    client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name=KERNEL,
                                     resources={"metadata": {"path": NOTEBOOKS}})
    client.execute()  # raises CellExecutionError with the failing cell and its traceback
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    return nb


def _images(nb):
    return sum(1 for c in nb.cells if c.cell_type == "code" for o in c.outputs
               if o.output_type in ("display_data", "execute_result") and "image/png" in o.get("data", {}))


def _text(nb):
    out = []
    for c in nb.cells:
        for o in c.get("outputs", []):
            out.append(o.get("text", "") + str(o.get("data", {}).get("text/plain", "")))
    return "\n".join(out)


def test_own_model_notebook_runs():
    nb = _execute("own_model.ipynb", timeout=900)
    text = _text(nb)
    assert "converged" in text
    assert _images(nb) >= 1


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(ALL) - FAST))
def test_scenario_notebook_runs(name):
    nb = _execute(name, timeout=3600)
    text = _text(nb)
    assert "valid plan" in text, f"{name}: no valid plan reported"
    assert _images(nb) >= 2, f"{name}: expected figures"
