"""The notebooks run top to bottom on the embedded data (small settings), and are stored without outputs."""
import os

import nbformat
import pytest
from nbclient import NotebookClient

from tiny_runs import compile_bound_env

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(f for f in os.listdir(os.path.join(REPO, "notebooks")) if f.endswith(".ipynb"))
FIGURES = {"01_physics_walkthrough.ipynb": 5, "02_train_and_sample.ipynb": 4, "03_physics_vs_baseline.ipynb": 3,
           "04_gradient_sanity.ipynb": 1}
# Notebook 04 runs with XLA's optimisations on: it runs its programs many times (a vmapped
# finite-difference batch per step, BoxOSQP's iterations), where the others compile much and run
# little (measured on 2 idle CPU cores, cold: 84 s at level 0 before its gradients shared one
# program and its finite differences one batch a step, 44 s now with optimisations on; notebook
# 02, under load: 106 s at level 0, 174 s with them on).
RUNTIME_BOUND = {"04_gradient_sanity.ipynb"}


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
    if name not in RUNTIME_BOUND:
        for variable, value in compile_bound_env().items():  # the kernel inherits them
            monkeypatch.setenv(variable, value)
    if name.startswith("03"):  # it reads the experiment the tests share (tests/tiny_runs.py)
        monkeypatch.setenv("JAXSTRUCT_EXPERIMENT_DIR", request.getfixturevalue("tiny_experiment")[0])
    monkeypatch.setenv("JAXSTRUCT_NOTEBOOK_OUT", str(tmp_path))
    nb = nbformat.read(os.path.join(REPO, "notebooks", name), as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": REPO}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert len(images) >= FIGURES[name], "the figures were drawn"
