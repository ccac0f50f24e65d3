"""Shape repair (``jaxstruct.physics.repair``, ``jaxstruct repair``): three broken versions of the
real PartNet chair, and two samples of a physics-trained model that the first repair could not
mend, become feasible with small changes, checked against scipy's exact QP."""

from __future__ import annotations

import os

import numpy as np
import pytest

import jaxstruct as js
from jaxstruct.frames import box_rotations
from jaxstruct.io import load_shape, save_shape
from jaxstruct.physics.pipeline import host_force_system, score_shapes
from jaxstruct.physics.reference import exact_moi
from jaxstruct.shape import Node, iter_nodes, leaf_boxes, leaf_labels, make_leaf

COMPILE_BOUND = True  # XLA's optimisations off for this module's programs (tests/conftest.py)

CHAIR = os.path.join(os.path.dirname(__file__), "data", "partnet_chair_example.json")
BACK, SEAT, FIRST_LEG = 0, 1, 2


def chair() -> Node:
    return load_shape(CHAIR)


def with_arm(lift: float) -> np.ndarray:
    """The chair plus an arm rest: a bar along the seat's left edge, in the seat's frame,
    ``lift`` above the seat's top (0: resting on it)."""
    boxes = leaf_boxes(chair())
    seat = boxes[SEAT]
    local = np.array([-0.28, seat[4] / 2 + 0.025 + lift, 0.08])
    arm = np.concatenate([seat[:3] + box_rotations(seat[None])[0] @ local, [0.06, 0.05, 0.3], seat[6:12]])
    return np.concatenate([boxes, arm[None]])


def short_leg(lift: float = 0.05) -> np.ndarray:
    """The chair with its first leg raised ``lift``: it hangs from the seat (needs tension)."""
    boxes = leaf_boxes(chair())
    boxes[FIRST_LEG, 1] += lift
    return boxes


def overhanging_back(z: float = -0.25) -> np.ndarray:
    """The back standing on the seat's rear edge with its centroid behind it: it tips over."""
    boxes = leaf_boxes(chair())
    boxes[BACK, 1] = boxes[SEAT, 1] + boxes[SEAT, 4] / 2 + boxes[BACK, 4] / 2
    boxes[BACK, 2] = z
    return boxes


CASES = {"hovering_arm": (with_arm(0.04), 0.06), "short_leg": (short_leg(), 0.06),
         "overhanging_back": (overhanging_back(), 0.05)}


def exact_reference(boxes: np.ndarray):
    (score,) = score_shapes([boxes])
    return score, exact_moi(host_force_system(boxes, score.interfaces))


@pytest.mark.parametrize("name", sorted(CASES))
def test_broken_chairs_are_repaired_with_small_changes(name):
    boxes, largest_change = CASES[name]
    before, reference = exact_reference(boxes)
    assert (not before.grounded.all()) or reference.moi > 1e-6  # broken: hovering or needs tension
    result = js.repair(boxes)
    assert result.feasible and result.iterations >= 1
    after, reference = exact_reference(result.boxes)
    assert reference.success and reference.moi < 1e-9 and after.moi < 1e-9  # scipy's exact QP agrees
    assert after.grounded.all() and after.hover_penalty == 0.0
    np.testing.assert_allclose(result.after.moi, after.moi, atol=1e-12)
    assert 0 < result.max_displacement <= largest_change
    np.testing.assert_array_equal(result.boxes[:, 6:], boxes[:, 6:])  # orientations kept


# samples of the physics model of the README's experiment (stop 40, aggregate prior, seed 0, objects
# 1 and 2) that stood but carried tension. The first repair left both infeasible: on the first the
# MOI / W0^2 term's gradient faded with the tension (300 steps, MOI 2.5e-7 -> 1.0e-7); on the
# second the line search met an interface appearing within reach, where J jumps (9 steps, MOI
# 1.9e-5 -> 7.3e-6). Bounds: the corner displacements measured (0.013, 0.070) with a margin.
SAMPLES = {"physics_sample_side_tension": 0.03, "physics_sample_reach_edge": 0.09}


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_generated_samples_that_carry_tension_are_repaired(name):
    shape = load_shape(os.path.join(os.path.dirname(__file__), "data", name + ".json"))
    boxes = leaf_boxes(shape)
    before, reference = exact_reference(boxes)
    assert before.grounded.all() and reference.moi > 1e-7  # it stands, but on tension
    result = js.repair(shape)
    assert result.feasible
    after, reference = exact_reference(result.boxes)
    assert reference.success and reference.moi < 1e-9 and after.moi < 1e-9 and after.grounded.all()
    assert 0 < result.max_displacement <= SAMPLES[name]
    np.testing.assert_array_equal(result.boxes[:, 6:], boxes[:, 6:])


def test_a_feasible_chair_is_left_as_it_is_and_a_shape_comes_back_as_a_shape():
    result = js.repair(chair())
    assert result.feasible and result.iterations == 0 and result.max_displacement == 0.0
    np.testing.assert_array_equal(result.boxes, leaf_boxes(chair()))
    np.testing.assert_array_equal(leaf_boxes(result.shape), result.boxes)
    assert list(result.after.labels) == leaf_labels(chair()) == leaf_labels(result.shape)


def test_an_arm_beyond_reach_is_brought_down_by_the_hover_penalty():
    # 0.2 above the seat is beyond the repair's reach (0.08): only the Hover Penalty moves it at first
    result = js.repair(with_arm(0.2))
    assert result.feasible and result.before.hover_penalty > 0 and result.after.grounded.all()
    moved = np.linalg.norm(result.boxes[:, :3] - with_arm(0.2)[:, :3], axis=1)
    assert np.argmax(moved) == len(moved) - 1  # the arm moved most


def test_cli_repairs_each_file_keeps_the_tree_and_reports_a_bad_one(tmp_path, capsys):
    from jaxstruct.cli import main
    from jaxstruct.shape import replace_leaf_boxes

    broken = tmp_path / "short_leg.json"
    save_shape(replace_leaf_boxes(chair(), short_leg()), broken)
    hovering = tmp_path / "arm.json"
    arm_chair = chair()
    arm_chair = arm_chair.replace(children=list(arm_chair.children)
                                  + [make_leaf("arm_horizontal_bar", with_arm(0.04)[-1], id=99)])
    save_shape(arm_chair, hovering)
    bad = tmp_path / "bad.json"
    bad.write_text('{"id": 0, "label": "chair", "box": [0, 0, 0]}')
    status = main(["repair", str(broken), str(bad), str(hovering), "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert status == 2
    errors = captured.err.strip().splitlines()
    assert len(errors) == 1 and "bad.json" in errors[0] and "Traceback" not in captured.err
    assert sorted(os.listdir(tmp_path / "out")) == ["arm.json", "short_leg.json"]
    for src, name in ((broken, "short_leg.json"), (hovering, "arm.json")):
        original, repaired = load_shape(src), load_shape(tmp_path / "out" / name)
        assert ([(p, n.label, len(n.children), n.edges) for p, n in iter_nodes(original)]
                == [(p, n.label, len(n.children), n.edges) for p, n in iter_nodes(repaired)])
        (score,) = js.physics([repaired])
        assert score.moi < 1e-9 and score.grounded.all()
    lines = captured.out.strip().splitlines()
    assert len(lines) == 2 and all("feasible" in line and "NOT" not in line for line in lines)
    assert "hovering parts 1 -> 0" in lines[1]


def test_the_experiments_repair_pass_counts_and_scores_the_repaired_samples():
    from jaxstruct.eval.physics_experiment import REPAIR_KEYS, REPORT_KEYS, report_markdown, repair_samples
    from jaxstruct.shape import replace_leaf_boxes

    sample = load_shape(os.path.join(os.path.dirname(__file__), "data", "physics_sample_side_tension.json"))
    samples = [chair(), replace_leaf_boxes(chair(), short_leg()), sample]
    repaired, scores = repair_samples(samples, [chair()])
    assert scores["feasible"] == [True, True, True] and scores["feasible_samples"] == 3
    assert scores["repaired_samples"] == 2 and scores["iterations"][0] == 0  # the chair stood already
    assert scores["hovering_samples"] == 0 and max(scores["moi"]) < 1e-9
    assert scores["displacement"][0] == 0.0 and scores["max_displacement"] == max(scores["displacement"]) > 0
    assert scores["median_displacement"] == pytest.approx(float(np.median(scores["displacement"][1:])))
    assert scores["coverage"] == 1.0 and scores["mmd"] >= 0  # the chair itself is among the samples
    np.testing.assert_array_equal(leaf_boxes(repaired[0]), leaf_boxes(chair()))
    summary = {"baseline": {**{k: 0.0 for k in REPORT_KEYS}, "repaired": {k: scores[k] for k in REPAIR_KEYS}}}
    details = {"config": "c.yaml", "seed": 0, "models": {"baseline": {"n_test": 1, "sample_prior": "aggregate"}}}
    text = report_markdown(summary, details, {"histograms": "h.png", "worst": "w.png"})
    assert "| repaired | baseline |" in text and "| feasible_samples | 3 |" in text and "| repaired_samples | 2 |" in text
