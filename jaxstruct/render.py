"""Pictures and meshes of box shapes: a matplotlib PNG (with interfaces and contact forces) and
GLB / OBJ export with trimesh.

World coordinates follow ``jaxstruct.shape``: y is up and a chair faces +z. Matplotlib's 3D axes
have z up, so points are drawn at ``(x, -z, y)`` (a proper rotation, not a mirror).
"""

from __future__ import annotations

import colorsys
import hashlib
import os
import re
from pathlib import Path
from typing import Sequence

import matplotlib.colors
import numpy as np
import trimesh
from matplotlib.figure import Figure  # files are drawn without pyplot: no backend is chosen here
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from jaxstruct._callable_module import make_callable
from jaxstruct.shape import box_corners

# Chair leaf labels (jaxstruct/data/chair_part_semantics.txt): backs blue, seats orange, legs and
# bases green, arms purple, heads pink, small hardware grey.
LABEL_COLORS = {
    "back_single_surface": "#4c72b0", "back_surface_vertical_bar": "#6a93d4",
    "back_surface_horizontal_bar": "#3a5a94", "back_frame_vertical_bar": "#7fa7dd",
    "back_frame_horizontal_bar": "#2d4a7c", "back_holistic_frame": "#9cbce6",
    "back_connector": "#23406e", "back_support": "#5a86b8",
    "seat_single_surface": "#dd8452", "seat_surface_bar": "#ea9e70", "seat_surface": "#dd8452",
    "seat_frame_bar": "#c0692f", "seat_holistic_frame": "#f2b68c", "seat_support": "#a5561f",
    "leg": "#55a868", "foot": "#3b8a4f", "runner": "#80c38d", "bar_stretcher": "#8f9a3a",
    "rocker": "#6b8e23", "central_support": "#2b7a4b", "pedestal": "#99cc77",
    "caster_stem": "#4d7d4d", "wheel": "#3a3a3a", "chair_base": "#55a868",
    "arm_sofa_style": "#8172b3", "arm_horizontal_bar": "#9d90d3", "arm_near_vertical_bar": "#6859a1",
    "arm_writing_table": "#b6a9e2", "arm_holistic_frame": "#57478e", "arm_connector": "#453879",
    "headrest": "#da8bc3", "head_connector": "#b25e9b",
    "knob": "#9a9a9a", "lever": "#777777",
}
INTERFACE_COLOR = "#f2c14e"
COMPRESSION_COLOR = "#1f5fd6"
TENSION_COLOR = "#d62728"
HOVER_COLOR = "#d62728"
GROUND_COLOR = "#b8b8b8"

# Corner indices of a box (``box_corners`` order: index = 4 ix + 2 iy + iz).
BOX_QUADS = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
BOX_TRIANGLES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                          [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # outward
BOX_EDGES = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7],
                      [0, 4], [1, 5], [2, 6], [3, 7]])
MESH_SUFFIXES = (".glb", ".obj")


# --------------------------------------------------------------------------- colours


def base_label(label: str) -> str:
    """``"chair/chair_base[2]/leg[0]" -> "leg"``: the last path component without its index."""
    return re.sub(r"\[\d+\]$", "", str(label).rsplit("/", 1)[-1])


def label_color(label: str) -> tuple[float, float, float]:
    """A fixed RGB colour (floats in [0, 1]) per label: the chair table, else a stable hash hue."""
    name = base_label(label)
    if name in LABEL_COLORS:
        return matplotlib.colors.to_rgb(LABEL_COLORS[name])
    digest = hashlib.md5(name.encode("utf-8")).digest()
    hue = digest[0] / 255.0
    lightness = 0.45 + 0.15 * digest[1] / 255.0
    saturation = 0.55 + 0.35 * digest[2] / 255.0
    return colorsys.hls_to_rgb(hue, lightness, saturation)


def label_color_rgba8(label: str, alpha: int = 255) -> np.ndarray:
    """``label_color`` as uint8 RGBA, shape (4,)."""
    rgb = np.round(np.asarray(label_color(label)) * 255.0)
    return np.array([*rgb, alpha], dtype=np.uint8)


# --------------------------------------------------------------------------- geometry helpers


def to_plot(points: np.ndarray) -> np.ndarray:
    """World ``(..., 3)`` (y up) to matplotlib's z-up frame: ``(x, y, z) -> (x, -z, y)``."""
    points = np.asarray(points, dtype=np.float64)
    return np.stack([points[..., 0], -points[..., 2], points[..., 1]], axis=-1)


def all_box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners of every box, shape (N, 8, 3)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 12)
    return np.stack([box_corners(box) for box in boxes]) if len(boxes) else np.zeros((0, 8, 3))


def scene_points(boxes: np.ndarray, interfaces: Sequence[np.ndarray], vertices) -> np.ndarray:
    """Every point the picture must contain, shape (M, 3), world frame."""
    parts = [all_box_corners(boxes).reshape(-1, 3)]
    parts += [np.asarray(polygon, dtype=np.float64).reshape(-1, 3) for polygon in interfaces]
    if vertices is not None:
        parts.append(np.asarray(vertices, dtype=np.float64).reshape(-1, 3))
    points = np.concatenate(parts) if parts else np.zeros((0, 3))
    return points if len(points) else np.zeros((1, 3))


def ground_square(points: np.ndarray, margin: float = 0.1) -> np.ndarray:
    """A horizontal square under the lowest point, world frame, shape (4, 3)."""
    lo, hi = points.min(0), points.max(0)
    center = (lo + hi) / 2
    half = max(hi[0] - lo[0], hi[2] - lo[2], 1e-3) * (0.5 + margin)
    y = lo[1]
    return np.array([[center[0] - half, y, center[2] - half], [center[0] + half, y, center[2] - half],
                     [center[0] + half, y, center[2] + half], [center[0] - half, y, center[2] + half]])


def force_arrows(vertices: np.ndarray, normals: np.ndarray, normal_forces: np.ndarray,
                 max_length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arrows of the force on part_b, ``f n``, scaled so the largest has ``max_length``.

    Returns ``(tails (K, 3), vectors (K, 3), is_compression (K,))`` for the forces above 0.1 % of the largest.
    """
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    forces = np.asarray(normal_forces, dtype=np.float64).reshape(-1)
    largest = np.abs(forces).max(initial=0.0)
    if largest <= 0.0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=bool)
    keep = np.abs(forces) > 1e-3 * largest
    vectors = normals[keep] * (forces[keep] / largest * max_length)[:, None]
    return vertices[keep], vectors, forces[keep] > 0


# --------------------------------------------------------------------------- PNG


def _draw_boxes(ax, corners: np.ndarray, labels: Sequence[str], hovering: np.ndarray) -> None:
    for box_corners_world, label, hovers in zip(corners, labels, hovering):
        quads = to_plot(box_corners_world)[BOX_QUADS]
        color = label_color(label)
        faces = Poly3DCollection(quads, facecolors=[(*color, 0.35)], edgecolors=[(*color, 0.9)],
                                 linewidths=0.8)
        if hovers:
            faces.set_edgecolor(HOVER_COLOR)
            faces.set_linestyle("--")
            faces.set_linewidth(1.4)
            faces.set_hatch("//")
        ax.add_collection3d(faces)


def _draw_hover_tags(ax, corners: np.ndarray, hovering: np.ndarray) -> None:
    for box_corners_world in corners[hovering]:
        anchor = box_corners_world[np.argmax(box_corners_world[:, 0] + box_corners_world[:, 2])]
        x, y, z = to_plot(anchor)
        ax.text(x, y, z, " hovering", color=HOVER_COLOR, fontsize=8, fontweight="bold", zorder=10,
                bbox={"facecolor": "white", "alpha": 0.75, "edgecolor": "none", "pad": 1.0})


def _draw_interfaces(ax, interfaces: Sequence[np.ndarray]) -> None:
    polygons = [to_plot(np.asarray(p, dtype=np.float64).reshape(-1, 3)) for p in interfaces if len(p) >= 3]
    if polygons:
        ax.add_collection3d(Poly3DCollection(polygons, facecolors=[(*matplotlib.colors.to_rgb(INTERFACE_COLOR), 0.85)],
                                             edgecolors="#7a5a00", linewidths=0.8))


def _draw_forces(ax, vertices, normals, normal_forces, max_length: float) -> tuple[bool, bool]:
    """Draw the arrows; returns (any compression drawn, any tension drawn)."""
    tails, vectors, compression = force_arrows(vertices, normals, normal_forces, max_length)
    for mask, color in ((compression, COMPRESSION_COLOR), (~compression, TENSION_COLOR)):
        if mask.any():
            start, step = to_plot(tails[mask]), to_plot(vectors[mask])
            ax.quiver(start[:, 0], start[:, 1], start[:, 2], step[:, 0], step[:, 1], step[:, 2],
                      color=color, linewidth=1.3, arrow_length_ratio=0.25)
    return bool(compression.any()), bool((~compression).any())


def _frame_axes(ax, points: np.ndarray) -> None:
    """Equal scale on all three axes around ``points`` (plot frame), no axis decorations."""
    lo, hi = points.min(0), points.max(0)
    center, half = (lo + hi) / 2, max((hi - lo).max() / 2, 1e-3) * 1.02
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(center[2] - half, center[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=1.2)
    ax.set_axis_off()


def _legend_handles(labels: Sequence[str], has_interfaces: bool, drawn_forces: tuple[bool, bool],
                    has_hover: bool) -> list:
    handles = [Patch(facecolor=label_color(name), edgecolor="none", alpha=0.8, label=name)
               for name in dict.fromkeys(base_label(label) for label in labels)]
    if has_interfaces:
        handles.append(Patch(facecolor=INTERFACE_COLOR, edgecolor="#7a5a00", label="interface"))
    if drawn_forces[0]:
        handles.append(Line2D([], [], color=COMPRESSION_COLOR, lw=2, label="compression"))
    if drawn_forces[1]:
        handles.append(Line2D([], [], color=TENSION_COLOR, lw=2, label="tension"))
    if has_hover:
        handles.append(Patch(facecolor="none", edgecolor=HOVER_COLOR, hatch="//", linestyle="--",
                             label="hovering (no ground path)"))
    handles.append(Patch(facecolor=GROUND_COLOR, alpha=0.5, label="ground"))
    return handles


def draw_scene(ax, boxes, labels, *, interfaces=(), vertices=None, normals=None, normal_forces=None,
               grounded=None) -> list:
    """Draw boxes ``(N, 12)`` with ``labels`` (N strings) on a matplotlib 3D axes; returns the
    legend handles (see ``render_png`` for the arguments).

    The camera looks from the front-right, slightly above; a ground square lies under the lowest point.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 12)
    labels = list(labels)
    if len(labels) != len(boxes):
        raise ValueError(f"render: {len(labels)} labels for {len(boxes)} boxes")
    interfaces = [np.asarray(p, dtype=np.float64).reshape(-1, 3) for p in interfaces]
    hovering = (np.zeros(len(boxes), dtype=bool) if grounded is None
                else ~np.asarray(grounded, dtype=bool).reshape(-1))
    corners = all_box_corners(boxes)
    points = scene_points(boxes, interfaces, vertices)
    ground = ground_square(points)
    ax.view_init(elev=18, azim=-58)
    ax.add_collection3d(Poly3DCollection([to_plot(ground)], facecolors=[(*matplotlib.colors.to_rgb(GROUND_COLOR), 0.35)],
                                         edgecolors=[(0.5, 0.5, 0.5, 0.6)]))
    _draw_boxes(ax, corners, labels, hovering)
    _draw_hover_tags(ax, corners, hovering)
    _draw_interfaces(ax, interfaces)
    drawn_forces = (False, False)
    if vertices is not None and normals is not None and normal_forces is not None:
        extent = np.ptp(points, axis=0).max()
        drawn_forces = _draw_forces(ax, vertices, normals, normal_forces, 0.2 * max(extent, 1e-3))
    _frame_axes(ax, to_plot(np.concatenate([points, ground])))
    return _legend_handles(labels, bool(interfaces), drawn_forces, bool(hovering.any()))


def render_png(path, boxes, labels, *, interfaces=(), vertices=None, normals=None, normal_forces=None,
               grounded=None, title=None, size=(800, 800), dpi=100, legend: bool = True) -> Path:
    """Draw boxes ``(N, 12)`` with ``labels`` (N strings) as a PNG of ``size`` pixels; returns the path.

    interfaces     polygons, each (k, 3), drawn filled
    vertices       (V, 3) force application points, with normals (V, 3) and normal_forces (V,)
                   (compression - tension, positive = compression): arrows of ``f n`` (the force
                   on part_b), scaled to the largest, blue for compression and red for tension
    grounded       (N,) bool: boxes with False are hatched with a dashed red outline and tagged
    legend         the label colours, interfaces, forces and hovering explained at the right
    """
    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    ax = fig.add_axes((0.0, 0.0, 0.74 if legend else 1.0, 0.94 if title else 1.0), projection="3d")
    handles = draw_scene(ax, boxes, labels, interfaces=interfaces, vertices=vertices, normals=normals,
                         normal_forces=normal_forces, grounded=grounded)
    if legend:
        fig.legend(handles=handles, loc="center right", fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    path = Path(path)
    fig.savefig(path, dpi=dpi, facecolor="white")
    return path


def render_grid(path, shapes, *, row_titles=(), column_titles=(), cell=(260, 260), dpi=100) -> Path:
    """Draw a grid of shapes (a list of rows, each a list of ``Node`` or None) as one PNG, each
    cell its leaf boxes coloured by label (no interfaces, forces or legend); returns the path.

    For side-by-side comparisons: ground-truth chairs against their reconstructions, samples.
    """
    from jaxstruct.shape import leaf_boxes, leaf_labels

    rows = [list(r) for r in shapes]
    n_rows, n_cols = len(rows), max((len(r) for r in rows), default=0)
    if not n_rows or not n_cols:
        raise ValueError("render_grid: no shapes")
    fig = Figure(figsize=(n_cols * cell[0] / dpi, n_rows * cell[1] / dpi), dpi=dpi)
    for i, row in enumerate(rows):
        for j, shape in enumerate(row):
            if shape is None:
                continue
            ax = fig.add_subplot(n_rows, n_cols, i * n_cols + j + 1, projection="3d")
            ax.view_init(elev=18, azim=-58)
            corners = all_box_corners(leaf_boxes(shape))
            _draw_boxes(ax, corners, leaf_labels(shape), np.zeros(len(corners), bool))
            _frame_axes(ax, to_plot(corners.reshape(-1, 3)))
            if i == 0 and j < len(column_titles):
                ax.set_title(column_titles[j], fontsize=8)
            if j == 0 and i < len(row_titles):
                ax.text2D(-0.05, 0.5, row_titles[i], transform=ax.transAxes, rotation=90,
                          va="center", ha="right", fontsize=9)
    fig.subplots_adjust(left=0.03, right=0.99, top=0.95, bottom=0.01, wspace=0.0, hspace=0.05)
    path = Path(path)
    fig.savefig(path, dpi=dpi, facecolor="white")
    return path


# --------------------------------------------------------------------------- meshes


def box_mesh(box: np.ndarray, label: str) -> trimesh.Trimesh:
    """One box as a closed, outward-wound mesh: 8 vertices, 12 faces, the label's colour."""
    mesh = trimesh.Trimesh(box_corners(box), BOX_TRIANGLES, process=False)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(label_color_rgba8(label), (8, 1)))
    return mesh


def interface_mesh(polygon: np.ndarray) -> trimesh.Trimesh:
    """A planar polygon ``(k, 3)`` as a two-sided triangle fan: k vertices, 2 (k - 2) faces."""
    polygon = np.asarray(polygon, dtype=np.float64).reshape(-1, 3)
    k = len(polygon)
    fan = np.stack([np.zeros(k - 2, dtype=np.int64), np.arange(1, k - 1), np.arange(2, k)], axis=1)
    mesh = trimesh.Trimesh(polygon, np.concatenate([fan, fan[:, ::-1]]), process=False)
    color = np.array([*np.round(np.asarray(matplotlib.colors.to_rgb(INTERFACE_COLOR)) * 255), 255], dtype=np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(color, (k, 1)))
    return mesh


def mesh_node_name(index: int, label: str) -> str:
    return f"part{index:02d}_{base_label(label)}"


def shape_scene(boxes, labels, interfaces=()) -> trimesh.Scene:
    """A trimesh scene: node ``partNN_<label>`` per box, ``interfaceNN`` per polygon with >= 3 corners."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 12)
    labels = list(labels)
    if len(labels) != len(boxes):
        raise ValueError(f"export_mesh: {len(labels)} labels for {len(boxes)} boxes")
    scene = trimesh.Scene()
    for index, (box, label) in enumerate(zip(boxes, labels)):
        name = mesh_node_name(index, label)
        scene.add_geometry(box_mesh(box, label), node_name=name, geom_name=name)
    for index, polygon in enumerate(p for p in interfaces if len(p) >= 3):
        name = f"interface{index:02d}"
        scene.add_geometry(interface_mesh(polygon), node_name=name, geom_name=name)
    return scene


def export_mesh(path, boxes, labels, interfaces=()) -> Path:
    """Write boxes ``(N, 12)`` (and interface polygons, each (k, 3)) as ``.glb`` or ``.obj``.

    One mesh per box (8 vertices, per-vertex colour of its label), named ``partNN_<label>``;
    interfaces as two-sided fans named ``interfaceNN``. OBJ keeps one ``o`` object per mesh with
    vertex colours; reload it with ``trimesh.load(path, split_objects=True, group_material=False)``.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ValueError(f"export_mesh: unknown mesh suffix {suffix or '(none)'!r} for {os.fspath(path)}; use .glb or .obj")
    scene = shape_scene(boxes, labels, interfaces)
    scene.export(path, file_type=suffix[1:])
    return path


make_callable(__name__)  # js.render(...) is jaxstruct.api.render (see jaxstruct._callable_module)
