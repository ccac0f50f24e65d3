"""The slow end-to-end commands: ``jaxstruct demo`` (what ``make demo`` runs) and ``bench train``.
Apart from tests/test_train.py so that the two xdist workers (``--dist loadfile``) share the load."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from jaxstruct.cli import main
from jaxstruct.train.config import load_config
from tiny_runs import REPO, metrics_rows, xla_optimisations_off

CONFIGS = os.path.join(REPO, "configs")
DEMO_EPOCHS = 3  # measured: train total 204 at step 5, 72 at step 45 (the end of epoch 3)


@pytest.mark.slow
def test_demo_trains_the_smoke_config_then_samples_and_scores(tmp_path, capsys):
    """``jaxstruct demo`` (what ``make demo`` runs): the smoke config trains end to end (3 of
    its 30 epochs: the test is of the pipeline, and the 450 steps were a third of the suite's
    longest worker), the samples are valid hierarchies, and each is scored by the physics core
    and rendered."""
    import jax

    from jaxstruct.io import load_shape

    out = tmp_path / "out"
    # float64 off, as in the process `make demo` starts (the tests run with it on: conftest); the
    # command turns it on for the physics, as it would there. The one training run of the suite
    # in a user's precision: notebook 02's kernel trains with it on, sharing the tests' programs.
    jax.config.update("jax_enable_x64", False)
    try:
        assert main(["demo", "--out", str(out), "--samples", "4", "--no-progress", f"train.epochs={DEMO_EPOCHS}"]) == 0
        assert jax.config.read("jax_enable_x64")  # the physics turned it on
    finally:
        jax.config.update("jax_enable_x64", True)
    printed = capsys.readouterr().out
    assert "checkpoint" in printed and "mean MOI" in printed
    rows = metrics_rows(str(out / "run"))
    train_totals = [float(r["total"]) for r in rows if r["split"] == "train"]
    assert train_totals[-1] < 0.5 * train_totals[0]
    with open(out / "run" / "summary.json") as f:
        run_summary = json.load(f)
    assert run_summary["epochs_completed"] == DEMO_EPOCHS
    assert DEMO_EPOCHS < load_config(os.path.join(CONFIGS, "smoke.yaml")).train.epochs
    assert run_summary["skipped_updates"] == 0
    with open(out / "summary.json") as f:
        summary = json.load(f)
    shapes = summary["shapes"]
    assert [r["name"] for r in shapes] == [f"sample_{i:02d}" for i in range(4)] + ["partnet_example"]
    for row in shapes:
        assert os.path.getsize(row["render"]) > 1000
        assert row["moi"] >= 0 and np.isfinite(row["grad_norm"])
        assert 0 <= row["hovering_parts"] <= row["parts"]
    real = shapes[-1]
    assert real["moi"] < 1e-9 and real["hovering_parts"] == 0 and real["status"] == "successful"  # it stands
    for i in range(4):
        load_shape(str(out / "samples" / f"sample_{i:02d}.json"))  # valid hierarchies (validated on load)
    assert summary["samples"]["n"] == 4


@pytest.mark.slow
def test_bench_train_reports_speed_and_the_recorded_baseline():
    import time

    from jaxstruct.bench.train import measure

    tick = time.perf_counter()
    with xla_optimisations_off():  # the report is checked, not the speed: two compiles, three steps
        result = measure(batch_size=4, feature_size=8, steps=3, distinct=2, backward=True)
    wall_s = time.perf_counter() - tick
    # the timed phases happen one after another inside the call: together they fit in its wall time
    assert 0 < result["compile_cold_s"] and 0 < result["step_s"]
    assert result["compile_cold_s"] + result["compile_warm_s"] + 3 * result["step_s"] < wall_s
    # warm: a second compile of the step, from the persistent cache the first one wrote
    assert result["compile_s"] == result["compile_cold_s"] and 0 < result["compile_warm_s"] < result["compile_cold_s"]
    assert result["steps_per_s"] == pytest.approx(1 / result["step_s"], rel=1e-12)
    assert result["shapes_per_s"] == pytest.approx(4 / result["step_s"], rel=1e-12)  # batch of 4
    # the PyTorch figure is the recorded 3.0 shapes/s (StructureNet train_box.py), never re-measured
    assert result["baseline_shapes_per_s"] == 3.0 and "not measured" in result["baseline"]
    assert result["speedup"] == pytest.approx(result["shapes_per_s"] / 3.0, rel=1e-12)
    assert result["meets_target"] == (result["shapes_per_s"] >= 90.0)
    assert (result["batch_size"], result["timed_steps"], result["distinct_chairs"]) == (4, 3, 2)
    assert np.isfinite(result["final_loss"])
    # box_points' two backward passes, timed in turn on one state: their ratio, and steps that
    # differ by float rounding only (the same gradient, other arithmetic)
    backward = result["backward"]
    assert backward["speedup"] == pytest.approx(backward["step_s"]["autodiff"] / backward["step_s"]["matmul"], rel=1e-12)
    assert backward["rounds"] == 3 and backward["matmul_compile_s"] > 0
    assert 0 <= backward["update_difference"] < 1e-4
