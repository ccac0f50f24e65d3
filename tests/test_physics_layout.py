"""One force system for both MOI solvers, one friction coefficient, and ``bench moi``'s report."""

import inspect
import json
import time

import numpy as np
import pytest

from jaxstruct.cli import build_parser, main
from jaxstruct.physics.force_model import FRICTION_COEFFICIENT
from jaxstruct.physics.reference import DEFAULT_ALPHA, equilibrium_matrix, exact_moi, make_force_system, seed_moi
from jaxstruct.physics.solver import Relaxation, dual_problem, primal_from_dual, solve_dual

COMPILE_BOUND = True  # XLA's optimisations off for this module's programs (tests/conftest.py)


def block_on_ground(centroid_x: float):
    """A unit-weight block on the ground (index 1) through 4 vertices at x in {0, 1}, z = ±0.5:
    compact, built by the reference's constructor."""
    vertices = np.array([[x, 0.0, z] for x in (0.0, 1.0) for z in (-0.5, 0.5)])
    return make_force_system(vertices, np.tile([0.0, 1.0, 0.0], (4, 1)), np.ones(4), np.zeros(4),
                             [[centroid_x, 0.5, 0.0]], [1.0])


def jax_moi(system) -> float:
    """The MOI of a force system by the JAX dual solve (forces back in weight units)."""
    problem, weight, _ = dual_problem(system, Relaxation())
    x = np.asarray(primal_from_dual(solve_dual(problem).multipliers, problem)) * float(weight)
    return float(np.sum(x[:, 4] ** 2))


@pytest.mark.parametrize("centroid_x, expected", [(0.4, 0.0), (1.5, 0.125), (2.0, 0.5)])
def test_a_reference_force_system_goes_straight_into_the_jax_solver(centroid_x, expected):
    # beyond the edge (x = 1) the pair at x = 0 pulls: tension (cx - 1) split over two vertices,
    # MOI = 2 ((cx - 1) / 2)^2 = (cx - 1)^2 / 2
    system = block_on_ground(centroid_x)
    assert system.vert_mask.all() and system.part_active.all()
    assert jax_moi(system) == pytest.approx(expected, rel=1e-4, abs=1e-12)
    assert exact_moi(system).moi == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_the_reference_refuses_a_padded_system():
    system = block_on_ground(1.5)
    padded = system._replace(vert_mask=np.array([True, True, True, False]))
    with pytest.raises(ValueError, match="compact"):
        equilibrium_matrix(padded)


def test_every_default_friction_coefficient_is_the_one_constant():
    defaults = {
        "cli": build_parser().parse_args(["moi", "A.json"]).alpha,
        "relaxation": Relaxation().alpha,
        "reference": DEFAULT_ALPHA,
        "seed_moi": inspect.signature(seed_moi).parameters["alpha"].default,
    }
    assert defaults == {name: FRICTION_COEFFICIENT for name in defaults}
    assert FRICTION_COEFFICIENT == 0.7  # the seed paper's value


def test_bench_moi_gives_the_seed_four_shapes_up_to_32_parts_by_default():
    args = build_parser().parse_args(["bench", "moi"])
    assert (args.seed_shapes, args.seed_max_parts) == (4, 32)


@pytest.mark.slow
def test_bench_moi_reports_ours_with_and_without_the_gradient(capsys):
    assert main(["bench", "moi", "--json", "--sizes", "8", "--shapes", "2", "--repeats", "1",
                 "--seed-shapes", "1"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["rows"]
    kept = {"size", "mean_parts", "mean_vertices", "buckets", "compile_s", "host_ms", "ours_device_ms",
            "ours_with_host_ms", "mean_newton_steps", "all_successful", "seed_ms", "speedup_device",
            "speedup_with_host", "seed_minus_ours_moi_max"}
    added = {"compile_no_grad_s", "ours_no_grad_device_ms", "ours_no_grad_with_host_ms", "seed_shapes",
             "seed_successful", "speedup_no_grad_device", "speedup_no_grad_with_host"}
    assert kept | added <= set(row)
    assert row["all_successful"] and row["seed_shapes"] == 1
    assert row["ours_no_grad_device_ms"] > 0 and row["ours_device_ms"] > 0
    assert row["ours_no_grad_with_host_ms"] == pytest.approx(row["ours_no_grad_device_ms"] + row["host_ms"])
    assert row["speedup_no_grad_device"] == pytest.approx(row["seed_ms"] / row["ours_no_grad_device_ms"])
    # the seed's trust-constr stops at its default tolerances: close to ours, not equal
    assert row["seed_minus_ours_moi_max"] < 1e-2


def test_bench_timings_are_interleaved_medians():
    from jaxstruct.bench.train import _median_times

    calls, durations = [], {"a": iter([0.0] + [0.001, 0.2, 0.002]), "b": iter([0.0] + [0.003, 0.003, 0.003])}

    def timed(name):
        def call():
            calls.append(name)
            time.sleep(next(durations[name]))
        return call

    median = _median_times({"a": timed("a"), "b": timed("b")}, rounds=3)
    assert calls == ["a", "b"] + ["a", "b"] * 3  # a warm call each, then one call each a round
    assert 0.002 <= median["a"] < 0.03  # the median, not the mean (0.068) nor the slow outlier
    assert 0.003 <= median["b"] < 0.03
