"""The notebooks run top to bottom on the embedded data (small settings), and are stored without outputs."""
import os

import nbformat
import pytest
from nbclient import NotebookClient

from tiny_runs import compile_bound_xla_flags

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(f for f in os.listdir(os.path.join(REPO, "notebooks")) if f.endswith(".ipynb"))
FIGURES = {"01_physics_walkthrough.ipynb": 5, "02_train_and_sample.ipynb": 4, "03_physics_vs_baseline.ipynb": 3,
           "04_gradient_sanity.ipynb": 1}


def test_the_notebooks_are_the_documented_ones_and_stored_without_outputs():
    assert NOTEBOOKS == sorted(FIGURES)
    with open(os.path.join(REPO, "README.md"), encoding="utf-8") as f:
        readme = f.read()
    for name in NOTEBOOKS:
        nb = nbformat.read(os.path.join(REPO, "notebooks", name), as_version=4)
        nbformat.validate(nb)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code and all(not c.outputs and c.execution_count is None for c in code), name
        assert f"notebooks/{name}" in readme, f"the README links {name}"


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_top_to_bottom(name, tmp_path, monkeypatch, request):
    monkeypatch.setenv("JAXSTRUCT_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("XLA_FLAGS", compile_bound_xla_flags())  # the kernel inherits it
    if name.startswith("03"):  # it reads the experiment the tests share (tests/tiny_runs.py)
        monkeypatch.setenv("JAXSTRUCT_EXPERIMENT_DIR", request.getfixturevalue("tiny_experiment")[0])
    monkeypatch.setenv("JAXSTRUCT_NOTEBOOK_OUT", str(tmp_path))
    nb = nbformat.read(os.path.join(REPO, "notebooks", name), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": REPO}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert len(images) >= FIGURES[name], "the figures were drawn"
