"""The Python API (``import jaxstruct as js``): shapes, physics, pictures, configs.

The model and training names are tested in tests/test_train.py, on its shared tiny run.
"""
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402
from shapes import floating_block, overhang  # noqa: E402

import jaxstruct as js  # noqa: E402
from jaxstruct.io import ShapeError, dumps_shape  # noqa: E402
from jaxstruct.physics.pipeline import score_shapes  # noqa: E402

COMPILE_BOUND = True  # XLA's optimisations off for this module's programs (tests/conftest.py)

CHAIR = os.path.join(os.path.dirname(__file__), "data", "partnet_chair_example.json")


def test_exports_are_the_documented_names():
    assert sorted(js.__all__) == sorted(["Model", "__version__", "leaf_boxes", "load_config", "load_model",
                                         "load_shape", "physics", "render", "repair", "save_shape", "to_trimesh",
                                         "train"])
    assert [name for name in js.__all__ if name != "__version__" and not callable(getattr(js, name))] == []


def test_shape_round_trip_and_leaf_boxes(tmp_path):
    chair = js.load_shape(CHAIR)
    js.save_shape(chair, tmp_path / "copy.json")
    again = js.load_shape(tmp_path / "copy.json")
    assert dumps_shape(again) == dumps_shape(chair)
    with open(CHAIR, encoding="utf-8") as f:
        assert json.loads(dumps_shape(chair)) == json.loads(f.read())  # exact round trip of the file
    boxes = js.leaf_boxes(chair)
    with open(CHAIR, encoding="utf-8") as f:
        raw_leaves = _json_leaves(json.load(f))
    assert boxes.dtype == np.float64
    np.testing.assert_array_equal(boxes, np.array([leaf["box"] for leaf in raw_leaves]))
    with pytest.raises(ShapeError, match="no_such.json"):
        js.load_shape(tmp_path / "no_such.json")


def _json_leaves(node: dict) -> list[dict]:
    """Leaves of a StructureNet JSON tree, depth first, read without the project's code."""
    children = node.get("children") or []
    return [node] if not children else [leaf for child in children for leaf in _json_leaves(child)]


def test_physics_takes_shapes_paths_and_boxes_and_matches_the_batched_scorer():
    chair = js.load_shape(CHAIR)
    scores = js.physics([chair, CHAIR, floating_block(), overhang(0.7)])
    direct = score_shapes([js.leaf_boxes(chair), floating_block(), overhang(0.7)])
    assert [s.moi for s in scores] == [direct[0].moi, direct[0].moi, direct[1].moi, direct[2].moi]
    assert scores[0].labels == tuple(n.label for n in _leaves(chair)) and scores[2].labels == ("part", "part")
    np.testing.assert_array_equal(scores[2].grounded, [True, False])  # the small cube hovers
    assert scores[2].hover_penalty > 0 and scores[0].hover_penalty == 0
    assert scores[3].moi > 1e-3  # the top cube's centre is past the bottom cube's edge
    np.testing.assert_array_equal(scores[3].normal_forces, scores[3].compression - scores[3].tension)
    assert scores[0].grad is None
    (single,) = js.physics(overhang(0.7))  # one (P, 12) array is one shape
    # alone or in a batch of four, the solve takes different steps to the same root, and the
    # polish's last round lands within rounding of it (measured: 6e-16 relative)
    assert single.moi == pytest.approx(scores[3].moi, rel=1e-12)
    with pytest.raises(ValueError, match=r"\(P, 12\)"):
        js.physics(np.zeros((3, 11)))


def test_physics_gradient_agrees_with_central_differences():
    boxes = overhang(0.7)
    (score,) = js.physics(boxes, grad=True)
    h = 1e-5
    for part, coordinate in [(1, 0), (1, 3), (0, 3)]:  # top cube's x, top cube's width, bottom cube's width
        plus, minus = boxes.copy(), boxes.copy()
        plus[part, coordinate] += h
        minus[part, coordinate] -= h
        up, down = js.physics([plus, minus])
        fd = ((up.moi + up.hover_penalty) - (down.moi + down.hover_penalty)) / (2 * h)
        assert score.grad[part, coordinate] == pytest.approx(fd, rel=1e-4, abs=1e-7)
    assert abs(score.grad[1, 0]) > 1e-2  # moving the top cube back matters


def _leaves(node):
    from jaxstruct.shape import iter_leaves

    return list(iter_leaves(node))


def test_render_writes_a_png_and_draws_into_a_notebook_axes(tmp_path):
    score = js.render(CHAIR, tmp_path / "chair.png")
    with Image.open(tmp_path / "chair.png") as image:
        assert image.size == (800, 800)
        pixels = np.asarray(image.convert("RGB"))
    assert (pixels < 250).any(axis=2).mean() > 0.05  # something was drawn on the white page
    assert score.moi == js.physics(CHAIR)[0].moi

    figure, (left, right) = plt.subplots(1, 2)
    try:
        js.render(score, left)  # a 2D axes becomes a 3D one in its place
        three_d = [ax for ax in figure.axes if ax.name == "3d"]
        assert len(three_d) == 1 and right in figure.axes and left not in figure.axes
        assert len(three_d[0].collections) >= len(score.boxes) + 1  # a polygon collection per box, and the ground
        assert three_d[0].get_title().startswith("MOI")
    finally:
        plt.close(figure)


def test_to_trimesh_has_a_mesh_per_leaf_and_exports_glb(tmp_path):
    chair = js.load_shape(CHAIR)
    scene = js.to_trimesh(chair)
    assert len(scene.geometry) == len(js.leaf_boxes(chair))
    bounds = scene.bounds
    corners = np.concatenate([_corners(b) for b in js.leaf_boxes(chair)])
    np.testing.assert_allclose(bounds, [corners.min(axis=0), corners.max(axis=0)], atol=1e-9)
    scene.export(tmp_path / "chair.glb")
    assert (tmp_path / "chair.glb").read_bytes()[:4] == b"glTF"


def _corners(box):
    from jaxstruct.shape import box_corners

    return box_corners(box)


def test_load_config_names_paths_and_overrides(tmp_path):
    from jaxstruct.train.config import load_config

    configs = os.path.join(os.path.dirname(__file__), "..", "configs")
    assert js.load_config("smoke") == load_config(os.path.join(configs, "smoke.yaml"))
    expected = load_config(os.path.join(configs, "smoke.yaml"), ["train.epochs=2", "model.feature_size=64"])
    assert js.load_config("smoke", train={"epochs": 2}, model__feature_size=64) == expected
    assert js.load_config() == load_config(None)
    with pytest.raises(ValueError, match="section__key"):
        js.load_config("smoke", epochs=2)
