"""PNG rendering and GLB / OBJ export (jaxstruct.render)."""

from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from jaxstruct.io import load_shape
from jaxstruct.render import (
    base_label, box_mesh, export_mesh, force_arrows, label_color, render_png, to_plot,
)
from jaxstruct.shape import leaf_boxes, leaf_labels, make_box

EXAMPLE = Path(__file__).parent / "data" / "partnet_chair_example.json"


def example_chair():
    root = load_shape(EXAMPLE)
    return leaf_boxes(root), leaf_labels(root)


def leg_interfaces(boxes: np.ndarray) -> list[np.ndarray]:
    """A square (4, 3) under every box's bottom centre, a stand-in for contact polygons."""
    squares = []
    for box in boxes:
        x, z = box[0], box[2]
        y = box[1] - box[4] / 2
        squares.append(np.array([[x - 0.03, y, z - 0.03], [x + 0.03, y, z - 0.03],
                                 [x + 0.03, y, z + 0.03], [x - 0.03, y, z + 0.03]]))
    return squares


def distinct_colors(path: Path) -> int:
    pixels = np.asarray(Image.open(path).convert("RGB")).reshape(-1, 3)
    coarse = np.unique(pixels // 32, axis=0)  # ignore anti-aliasing shades
    return len(coarse)


def test_labels_map_to_fixed_colors():
    assert base_label("chair/chair_base[2]/leg[0]") == "leg"
    # the table's "#55a868", whatever the path and index
    for label in ("leg", "chair/chair_base[2]/leg[1]"):
        assert label_color(label) == pytest.approx((0x55 / 255, 0xA8 / 255, 0x68 / 255), abs=1e-12)
    assert label_color("back_single_surface") == pytest.approx((0x4C / 255, 0x72 / 255, 0xB0 / 255), abs=1e-12)
    # an unknown label: md5("some_new_part") starts 171, 57, 40, giving hue 171/255, lightness
    # 0.45 + 0.15 * 57/255 and saturation 0.55 + 0.35 * 40/255, a blue, the same in every process
    # (a literal: Python's salted hash() would not be)
    for label in ("some_new_part", "chair/other[3]/some_new_part[0]"):
        assert label_color(label) == pytest.approx((0.2048056584571544, 0.1910415224913494, 0.7760173010380623),
                                                   abs=1e-12)


def test_plot_frame_is_a_rotation():
    basis = to_plot(np.eye(3))
    assert np.linalg.det(basis) == pytest.approx(1.0)
    np.testing.assert_allclose(to_plot([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0])  # y up -> plot z up


def test_force_arrows_scale_to_the_largest_and_split_by_sign():
    vertices = np.zeros((3, 3))
    normals = np.tile([0.0, 1.0, 0.0], (3, 1))
    tails, vectors, compression = force_arrows(vertices, normals, [2.0, -1.0, 0.0], max_length=0.5)
    assert len(tails) == 2  # the zero force is dropped
    np.testing.assert_allclose(vectors, [[0, 0.5, 0], [0, -0.25, 0]])
    assert compression.tolist() == [True, False]


def test_render_png_writes_an_image_of_the_requested_size(tmp_path):
    boxes, labels = example_chair()
    vertices = np.array([b[:3] - [0, b[4] / 2, 0] for b in boxes])
    normals = np.tile([0.0, 1.0, 0.0], (len(boxes), 1))
    forces = np.linspace(-1.0, 2.0, len(boxes))
    grounded = np.ones(len(boxes), dtype=bool)
    grounded[2] = False
    path = render_png(tmp_path / "chair.png", boxes, labels, interfaces=leg_interfaces(boxes),
                      vertices=vertices, normals=normals, normal_forces=forces, grounded=grounded,
                      title="example chair", size=(640, 480))
    assert path.exists()
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        assert image.format == "PNG" and image.size == (640, 480)
    assert distinct_colors(path) >= 6


def test_render_png_without_extras(tmp_path):
    boxes = np.stack([make_box((0, 0.5, 0), (1, 1, 1))])
    path = render_png(tmp_path / "one.png", boxes, ["seat_single_surface"])
    with Image.open(path) as image:
        assert image.size == (800, 800)
    with pytest.raises(ValueError, match="labels"):
        render_png(tmp_path / "bad.png", boxes, ["a", "b"])


def test_box_mesh_is_closed_and_outward():
    mesh = box_mesh(make_box((1, 2, 3), (1, 2, 3), (0, 0, 1), (0, 1, 0)), "leg")
    assert len(mesh.vertices) == 8 and len(mesh.faces) == 12
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(6.0)


@pytest.mark.parametrize("suffix", [".glb", ".obj"])
def test_export_mesh_round_trips_through_trimesh(tmp_path, suffix):
    boxes, labels = example_chair()
    interfaces = leg_interfaces(boxes)[:2]
    path = export_mesh(tmp_path / f"chair{suffix}", boxes, labels, interfaces)
    scene = trimesh.load(path, force="scene", process=False, split_objects=True, group_material=False)
    geometry = scene.geometry
    box_names = sorted(name for name in geometry if name.startswith("part"))
    interface_names = sorted(name for name in geometry if name.startswith("interface"))
    assert len(box_names) == len(boxes) and len(interface_names) == 2
    assert all(len(geometry[name].vertices) == 8 for name in box_names)
    assert all(len(geometry[name].vertices) == 4 for name in interface_names)
    leg_names = [name for name in box_names if name.endswith("_leg")]
    assert len(leg_names) == 4
    leg_color = geometry[leg_names[0]].visual.vertex_colors[0, :3]
    back_color = geometry[box_names[0]].visual.vertex_colors[0, :3]
    assert not np.array_equal(leg_color, back_color)
    np.testing.assert_allclose(np.asarray(label_color("leg")) * 255, leg_color, atol=1)
    all_corners = np.concatenate([np.asarray(geometry[name].vertices) for name in box_names])
    assert np.abs(all_corners).max() < 2.0


def test_export_mesh_rejects_unknown_suffix(tmp_path):
    boxes, labels = example_chair()
    with pytest.raises(ValueError, match="suffix") as error:
        export_mesh(tmp_path / "chair.stl", boxes, labels)
    assert "\n" not in str(error.value)
    assert not (tmp_path / "chair.stl").exists()


def test_render_grid_draws_each_cell(tmp_path):
    from PIL import Image

    from jaxstruct.render import render_grid
    from jaxstruct.shape import make_box, make_leaf, make_node

    chair = make_node("chair", [make_leaf("seat_surface", make_box((0, 0.5, 0), (1, 0.1, 1))),
                                make_leaf("leg", make_box((0, 0.2, 0), (0.1, 0.5, 0.1)))])
    path = render_grid(tmp_path / "grid.png", [[chair, None, chair], [chair]],
                       row_titles=["a", "b"], column_titles=["x", "y", "z"], cell=(100, 120))
    image = np.asarray(Image.open(path).convert("L"))
    assert image.shape == (240, 300)
    # the empty cell (row 0, column 1) is blank; the drawn ones are not
    blank = image[20:110, 110:190]
    drawn = image[20:110, 10:90]
    assert blank.min() > 250 and drawn.min() < 200
    with pytest.raises(ValueError, match="no shapes"):
        render_grid(tmp_path / "none.png", [])
