"""Procedural PartNet-style chairs: the project's embedded default dataset.

``generate_chair(rng)`` returns one StructureNet hierarchy (``jaxstruct.shape.Node``) with
PartNet chair labels; ``generate_dataset(out_dir, n)`` writes a directory laid out like
StructureNet's ``data/partnetdata/chair_hier/``.

Frame and scale
    y is up, the seat's front faces +z, x is the width (PartNet's frame, as in
    ``tests/data/partnet_chair_example.json``). Chairs are about 0.55–0.8 wide, 1.2–1.95 tall
    and 0.5–0.85 deep; the bounding box is centred on the origin in y and z, the seat on x = 0.

Structure (labels are the last component of a path in ``chair_part_semantics.txt``)
    chair ─ chair_back ─ back_surface ─ back_single_surface | back_surface_vertical_bar… (+ a
                       │                 back_surface_horizontal_bar on top) | back_surface_horizontal_bar…
                       └ back_frame ─ back_frame_vertical_bar…, back_frame_horizontal_bar
          ─ chair_seat ─ seat_surface ─ seat_single_surface | seat_surface_bar…
                       └ seat_frame ─ seat_frame_bar ×2 (slatted seats only, which have no arms)
          ─ chair_base ─ regular_leg_base ─ leg ×4, bar_stretcher…
                       | star_leg_base ─ central_support (column), central_support (hub),
                       │                 star_leg_set ─ leg ×n, caster ×n ─ wheel, caster_stem
                       | pedestal_base ─ pedestal, central_support
          ─ chair_arm ×2 ─ arm_horizontal_bar, arm_near_vertical_bar…   (optional)
          ─ chair_head ─ headrest, head_connector…                      (optional)
    Back types (``BACK_TYPES``): one panel; vertical bars under a top bar; a ladder of
    horizontal slats each resting on a pair of frame segments; a frame (two posts and a top bar)
    around a panel or vertical bars. Base types: ``BASE_TYPES``. Without ``n_parts`` no node has
    more than ``MAX_CHILDREN`` (StructureNet's ``max_child_num``) children. Leaves are in
    depth-first order, node ids count depth-first from 0.

Feasible by construction (no defects)
    Parts that touch interpenetrate by ``pen`` (0.005–0.009 per chair, measured at the
    shallowest point of the contact, so tilted faces stay fully in contact); parts that do not
    touch are at least ``MIN_CLEARANCE`` apart, above the physics' contact tolerance (0.01). The
    load path uses compression and friction only: legs push into the seat underside, the back's
    parts and the arms' near-vertical bars stand on the seat top, arm bars and head rests rest
    on top of what carries them, stretchers (and a panel between back posts) are clamped
    between two legs (posts) and the legs take the clamping force into the ground.
    Every lowest part (legs, wheels, a star base's hub, a pedestal) ends at the same y. The
    back's tilt is bounded so that the centre of mass of the back and head rest stays over the
    back's footprint; star and pedestal bases put their column under the centre of mass of
    everything it carries (volume-weighted, density 1).
    A star base has a ``central_support`` hub on the ground under the legs' inner ends: with
    compression and friction only, legs resting on casters at their tips cannot carry a central
    column (each leg would be a cantilever), so the hub carries the column and the legs' inner
    ends, and the casters carry the legs' outer ends.

Defects (``DEFECTS``)
    ``hovering``: the head rest (or, without one, an arm's horizontal bar) is lifted until a
    0.03–0.08 gap separates it from everything. ``short_leg``: one leg ends 0.04–0.07 above the ground.
    ``overhanging_back``: the back (all its parts full depth) and head rest move back until only
    12–30 % of the back's depth is over the seat, so its centre of mass is behind the seat.
    ``tilted_legs``: the four legs lean the same way by 25–35° (the base racks; they still reach
    the ground; only the top face's highest corner reaches into the seat). ``short_leg`` and
    ``tilted_legs`` imply a regular four-leg base (``tilted_legs`` also a one-piece seat and no
    stretchers); ``hovering`` implies a head rest or arms. Checked on samples with the host
    force model (``jaxstruct.geometry.interfaces`` + ``jaxstruct.physics.reference``, least
    total tension by LP): feasible chairs need none, each defect needs some (hovering: a part
    is not grounded).

Sibling edges (StructureNet's JSON, facts from github.com/daerduoCarey/structurenet)
    * ``code/data.py``, ``Tree.Node`` docstring (lines 64–81): ``part_a``/``part_b`` index the
      parent's children; ADJ edges have no params; ROT_SYM params are 0–2 a pivot point, 3–5
      the unit axis, 6 the angle in radians; TRANS_SYM 0–2 the translation vector; REF_SYM 0–2
      the midpoint of the segment joining the two box centres, 3–5 the unit normal of the
      reflection plane; ``dist`` is optional (ADJ: closest distance, SYM: chamfer distance).
    * ``PartNetDataset.load_object`` (lines 392–396) copies each edge dict as is and only turns
      ``params``, when present, into a float tensor; ``edge_tensors`` (258–274) reads only
      part_a, part_b and type and adds the reverse direction itself. ``model_box.py``
      (lines 583–589) recomputes every symmetry transform from the boxes with
      ``compute_sym.compute_{rot,trans,ref}_sym``; stored params are never used in training.
    * ``code/compute_sym.py``: trans ``B = A + t`` with ``t = c_B - c_A`` (lines 15, 20); ref
      ``m = (c_A + c_B) / 2``, ``d = (c_B - c_A) / |c_B - c_A|`` (lines 27–32); rot
      ``B = Rot(A - pt, nor, angle) + pt`` with ``angle = arccos(..)`` in [0, π] (lines 42, 78).
    * The released data (``tests/data/partnet_chair_example.json``) writes ``"params": []`` for
      every edge, no ``dist``, and lists every edge in both directions (data.py's docstring,
      lines 66–70, says an ADJ edge is stored A→B only; the loader accepts both).
    Here: ADJ edges are written with ``"params": []`` (as the released data), both directions,
    between children whose subtrees have leaves within ``CONTACT_TOL``. Symmetry edges are
    written, both directions, between same-label siblings only where the symmetry holds
    exactly for every leaf (checked on the box corners), with the documented params: TRANS_SYM
    ``c_b - c_a`` (3); REF_SYM ``(c_a + c_b) / 2`` and ``(c_b - c_a) / |c_b - c_a|`` (6);
    ROT_SYM pivot, unit axis and angle in (0, π] (7), rotating about a vertical axis through the
    sibling group's centre (the axis is flipped rather than the angle made negative, like
    ``compute_sym``). ``c`` is the box centre of a leaf and the mean of the leaf centres of an
    inner node (the same map carries every leaf). No ``dist`` is written.

Dataset layout (StructureNet's ``chair_hier/``, from its ``data/partnetdata/README.md`` and
``code/scripts/*.sh``)
    ``<id>.json`` per shape; ``train.txt``, ``val.txt``, ``test.txt`` (one id a line) and
    ``train_no_other_less_than_10_parts.txt`` (etc.: the shapes whose nodes all have at most 10
    children; every synthetic part is labelled, so there is no "other").
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
from typing import Callable, Sequence

import numpy as np

from jaxstruct.io import save_shape
from jaxstruct.shape import Edge, Node, iter_leaves, make_box, make_leaf, make_node

DEFECTS = ("hovering", "short_leg", "overhanging_back", "tilted_legs")
BACK_TYPES = ("single_surface", "vertical_bars", "horizontal_bars", "frame")
SEAT_TYPES = ("single_surface", "slats")
BASE_TYPES = ("regular_leg_base", "star_leg_base", "pedestal_base")
STRETCHER_LAYOUTS = ("none", "sides", "h", "box")
MAX_CHILDREN = 10  # StructureNet's --max_child_num
CONTACT_TOL = 0.01  # boxes closer than this touch (jaxstruct.geometry's ContactConfig.contact_tol)
MIN_CLEARANCE = 0.015  # the smallest gap between parts that do not touch
N_PARTS_RANGE = (4, 64)  # n_parts targets generate_chair accepts
N_PARTS_TOLERANCE = 0.2  # leaf counts land within this fraction of the target
SPLIT_NAMES = ("train", "val", "test")
DEFAULT_SPLITS = (0.8, 0.1, 0.1)
SUBSET_SUFFIX = "_no_other_less_than_10_parts"

_SYM_TOL = 1e-6
_UP = np.array([0.0, 1.0, 0.0])


# ----------------------------------------------------------------------------- small geometry

def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(angle: float) -> np.ndarray:
    """Rotation about +y; maps +z to ``_heading(angle)``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _heading(angle: float) -> np.ndarray:
    """Horizontal unit vector (3,) at ``angle`` from +z towards +x."""
    return np.array([math.sin(angle), 0.0, math.cos(angle)])


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Right-handed rotation (3, 3) by ``angle`` about unit ``axis`` (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def _frame_from_up(up: np.ndarray, ref_x: np.ndarray = np.array([1.0, 0.0, 0.0])) -> np.ndarray:
    """Rotation (3, 3) whose y column is ``up`` (normalised) and x column is ``ref_x`` made
    orthogonal to it."""
    y = up / np.linalg.norm(up)
    x = ref_x - np.dot(ref_x, y) * y
    x = x / np.linalg.norm(x)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def _box(center, size, rot: np.ndarray | None = None) -> np.ndarray:
    """A 12-float box from a centre (3,), a size (3,) and a rotation (3, 3) (columns = axes)."""
    rot = np.eye(3) if rot is None else rot
    return make_box(np.asarray(center, float), np.asarray(size, float), rot[:, 0], rot[:, 1])


def _rotation_of(box: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) of a box this module built (its axes are orthonormal)."""
    x, y = box[6:9], box[9:12]
    return np.stack([x, y, np.cross(x, y)], axis=1)


def _moved(box: np.ndarray, offset) -> np.ndarray:
    out = box.copy()
    out[0:3] += np.asarray(offset, float)
    return out


def _transformed(box: np.ndarray, rot: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The box moved rigidly: ``x -> rot @ x + offset``."""
    return make_box(rot @ box[0:3] + offset, box[3:6], rot @ box[6:9], rot @ box[9:12])


def _corners(boxes: np.ndarray) -> np.ndarray:
    """Corners of boxes (n, 12) as this module builds them: (n, 8, 3)."""
    boxes = np.asarray(boxes, float).reshape(-1, 12)
    x, y = boxes[:, 6:9], boxes[:, 9:12]
    axes = np.stack([x, y, np.cross(x, y)], axis=2)  # (n, 3, 3) columns
    signs = np.array(list(itertools.product((-0.5, 0.5), repeat=3)))  # (8, 3)
    local = signs[None] * boxes[:, None, 3:6]
    return boxes[:, None, 0:3] + np.einsum("nij,nkj->nki", axes, local)


def pairwise_box_gaps(boxes: np.ndarray) -> np.ndarray:
    """Separating-axis gaps between all pairs of boxes (n, 12): (n, n), diagonal -inf.

    The gap is the largest separation over the 15 SAT axes: positive for disjoint boxes (a
    lower bound on their distance), negative for overlapping ones (minus the smallest overlap
    along the tested axes, i.e. about the penetration depth).
    """
    boxes = np.asarray(boxes, float).reshape(-1, 12)
    n = len(boxes)
    x = boxes[:, 6:9] / np.linalg.norm(boxes[:, 6:9], axis=1, keepdims=True)
    y = boxes[:, 9:12] - np.sum(boxes[:, 9:12] * x, axis=1, keepdims=True) * x
    y = y / np.linalg.norm(y, axis=1, keepdims=True)
    dirs = np.stack([x, y, np.cross(x, y)], axis=1)  # (n, 3, 3), rows are unit axes
    half = boxes[:, 3:6] / 2
    a_dirs = np.broadcast_to(dirs[:, None], (n, n, 3, 3))
    b_dirs = np.broadcast_to(dirs[None, :], (n, n, 3, 3))
    cross = np.cross(a_dirs[:, :, :, None, :], b_dirs[:, :, None, :, :]).reshape(n, n, 9, 3)
    axes = np.concatenate([a_dirs, b_dirs, cross], axis=2)  # (n, n, 15, 3)
    norms = np.linalg.norm(axes, axis=3)
    valid = norms > 1e-9
    axes = axes / np.where(valid, norms, 1.0)[..., None]
    delta = boxes[None, :, 0:3] - boxes[:, None, 0:3]  # (n, n, 3), from box i to box j
    dist = np.abs(np.einsum("ijax,ijx->ija", axes, delta))
    r_a = np.einsum("ijak,ik->ija", np.abs(np.einsum("ijax,ikx->ijak", axes, dirs)), half)
    r_b = np.einsum("ijak,jk->ija", np.abs(np.einsum("ijax,jkx->ijak", axes, dirs)), half)
    gaps = np.where(valid, dist - r_a - r_b, -np.inf).max(axis=2)
    np.fill_diagonal(gaps, -np.inf)
    return gaps


def leaf_contacts(root: Node, tol: float = CONTACT_TOL) -> np.ndarray:
    """Which leaves (depth-first order) touch: (n_leaves, n_leaves) bool, diagonal False."""
    boxes = np.stack([np.asarray(leaf.box, float) for leaf in iter_leaves(root)])
    touching = pairwise_box_gaps(boxes) <= tol
    np.fill_diagonal(touching, False)
    return touching


# ----------------------------------------------------------------------------- structure plan

@dataclasses.dataclass(frozen=True)
class _Plan:
    """The discrete structure of one chair."""

    back: str
    back_bars: int  # vertical_bars: bars; horizontal_bars: slats; frame: bars (0 = one panel)
    seat: str
    seat_slats: int
    base: str
    stretchers: str  # regular_leg_base only
    stretcher_levels: int  # "sides" and "box": rings of stretchers stacked up the legs
    star_legs: int
    arm_bars: int  # near-vertical bars per arm; 0 = no arms
    head: bool
    head_connectors: int

    def leaf_count(self) -> int:
        back = {"single_surface": 1, "vertical_bars": self.back_bars + 1,
                "horizontal_bars": 3 * (self.back_bars + 1), "frame": 3 + max(self.back_bars, 1)}[self.back]
        seat = 1 if self.seat == "single_surface" else self.seat_slats + 2
        stretchers = {"none": 0, "sides": 2 * self.stretcher_levels, "h": 3,
                      "box": 4 * self.stretcher_levels}[self.stretchers]
        base = {"regular_leg_base": 4 + stretchers, "star_leg_base": 3 * self.star_legs + 2,
                "pedestal_base": 2}[self.base]
        arms = 2 * (1 + self.arm_bars) if self.arm_bars else 0
        head = 1 + self.head_connectors if self.head else 0
        return back + seat + base + arms + head


# Bounds of the knobs when fitting an n_parts target (spacing limits keep parts apart).
_FIT_BOUNDS = {"vertical_bars": (2, 13), "horizontal_bars": (1, 7), "frame": (0, 8),
               "single_surface": (0, 0), "seat_slats": (3, 7), "stretcher_levels": (1, 3),
               "star_legs": (4, 12), "arm_bars": (0, 6), "head_connectors": (0, 5)}


def _choice(rng: np.random.Generator, options: Sequence[str], weights: Sequence[float]) -> str:
    return options[int(rng.choice(len(options), p=np.asarray(weights) / np.sum(weights)))]


def _natural_plan(rng: np.random.Generator, defects: frozenset[str]) -> _Plan:
    """A plan sampled like a PartNet chair: at most MAX_CHILDREN children per node."""
    back = _choice(rng, BACK_TYPES, (0.35, 0.2, 0.2, 0.25))
    back_bars = {"single_surface": 0, "vertical_bars": int(rng.integers(3, 8)),
                 "horizontal_bars": int(rng.integers(1, 4)),
                 "frame": 0 if rng.random() < 0.5 else int(rng.integers(2, 7))}[back]
    base = _choice(rng, BASE_TYPES, (0.5, 0.3, 0.2))
    if defects & {"short_leg", "tilted_legs"}:
        base = "regular_leg_base"
    regular = base == "regular_leg_base"
    seat = "slats" if regular and rng.random() < 0.2 and "tilted_legs" not in defects else "single_surface"
    seat_slats = int(rng.integers(3, 8)) if seat == "slats" else 0
    stretchers = _choice(rng, STRETCHER_LAYOUTS, (0.4, 0.15, 0.15, 0.3)) if regular else "none"
    if "tilted_legs" in defects:
        stretchers = "none"
    arm_bars = int(rng.integers(1, 3)) if rng.random() < 0.4 and seat != "slats" else 0
    head = bool(rng.random() < 0.25)
    head_connectors = int(rng.integers(0, 3)) if head else 0
    if "hovering" in defects and not head and not arm_bars:
        head = True
    return _Plan(back=back, back_bars=back_bars, seat=seat, seat_slats=seat_slats, base=base,
                 stretchers=stretchers, stretcher_levels=1, star_legs=5, arm_bars=arm_bars,
                 head=head, head_connectors=head_connectors)


def _plan_allowed(plan: _Plan, defects: frozenset[str]) -> bool:
    lo, hi = _FIT_BOUNDS[plan.back]
    checks = [lo <= plan.back_bars <= hi,
              plan.seat != "slats" or _FIT_BOUNDS["seat_slats"][0] <= plan.seat_slats <= _FIT_BOUNDS["seat_slats"][1],
              _FIT_BOUNDS["stretcher_levels"][0] <= plan.stretcher_levels <= _FIT_BOUNDS["stretcher_levels"][1],
              _FIT_BOUNDS["star_legs"][0] <= plan.star_legs <= _FIT_BOUNDS["star_legs"][1],
              _FIT_BOUNDS["arm_bars"][0] <= plan.arm_bars <= _FIT_BOUNDS["arm_bars"][1],
              _FIT_BOUNDS["head_connectors"][0] <= plan.head_connectors <= _FIT_BOUNDS["head_connectors"][1],
              plan.head or plan.head_connectors == 0,
              "hovering" not in defects or plan.head or plan.arm_bars > 0,
              plan.seat != "slats" or plan.arm_bars == 0,
              "tilted_legs" not in defects or (plan.stretchers == "none" and plan.seat == "single_surface")]
    return all(checks)


def _plan_steps(plan: _Plan) -> list[_Plan]:
    """Plans one knob away from ``plan``."""
    r = dataclasses.replace
    steps = [r(plan, back_bars=plan.back_bars + d) for d in (-1, 1)]
    steps += [r(plan, arm_bars=plan.arm_bars + d) for d in (-1, 1)]
    if plan.seat == "slats":
        steps += [r(plan, seat_slats=plan.seat_slats + d) for d in (-1, 1)]
    if plan.base == "regular_leg_base":
        if plan.stretchers in ("sides", "box"):
            steps += [r(plan, stretcher_levels=plan.stretcher_levels + d) for d in (-1, 1)]
        if plan.stretchers == "none":
            steps += [r(plan, stretchers=s, stretcher_levels=1) for s in ("sides", "h", "box")]
        elif plan.stretcher_levels == 1:
            steps.append(r(plan, stretchers="none"))
    if plan.base == "star_leg_base":
        steps += [r(plan, star_legs=plan.star_legs + d) for d in (-1, 1)]
    if plan.head:
        steps += [r(plan, head_connectors=plan.head_connectors + d) for d in (-1, 1)]
        if plan.head_connectors == 0:
            steps.append(r(plan, head=False))
    else:
        steps.append(r(plan, head=True, head_connectors=0))
    return steps


def _fitted_plan(rng: np.random.Generator, target: int, defects: frozenset[str]) -> _Plan:
    """A plan whose leaf count is as close to ``target`` as a random descent gets."""
    best, best_miss = None, None
    for _ in range(40):
        plan = _natural_plan(rng, defects)
        if not _plan_allowed(plan, defects):
            continue
        miss = abs(plan.leaf_count() - target)
        for _ in range(500):
            if miss == 0:
                break
            closer = [p for p in _plan_steps(plan)
                      if _plan_allowed(p, defects) and abs(p.leaf_count() - target) < miss]
            if not closer:
                break
            plan = closer[int(rng.integers(len(closer)))]
            miss = abs(plan.leaf_count() - target)
        if best is None or miss < best_miss:
            best, best_miss = plan, miss
        if best_miss <= max(1, round(0.05 * target)):
            break
    if best_miss > N_PARTS_TOLERANCE * target:
        raise ValueError(f"n_parts={target}: no chair structure lands within "
                         f"{N_PARTS_TOLERANCE:.0%} (closest has {best.leaf_count()} parts)")
    return best


# ----------------------------------------------------------------------------- part trees

@dataclasses.dataclass
class _Part:
    """A node under construction: leaves hold a box (12,), inner nodes children."""

    label: str
    box: np.ndarray | None = None
    children: list["_Part"] = dataclasses.field(default_factory=list)


def _leaf(label: str, center, size, rot: np.ndarray | None = None) -> _Part:
    return _Part(label, box=_box(center, size, rot))


def _group(label: str, children: list[_Part]) -> _Part:
    return _Part(label, children=children)


def _leaves(part: _Part) -> list[_Part]:
    if part.box is not None:
        return [part]
    return [leaf for child in part.children for leaf in _leaves(child)]


def _transform_parts(parts: list[_Part], rot: np.ndarray, offset: np.ndarray) -> None:
    for part in parts:
        for leaf in _leaves(part):
            leaf.box = _transformed(leaf.box, rot, offset)


def _center_of_mass(parts: list[_Part]) -> np.ndarray:
    """Volume-weighted mean of the leaf centres (3,)."""
    boxes = np.stack([leaf.box for part in parts for leaf in _leaves(part)])
    volumes = np.prod(boxes[:, 3:6], axis=1)
    return volumes @ boxes[:, 0:3] / volumes.sum()


def _spread(lo: float, hi: float, count: int) -> np.ndarray:
    """``count`` evenly spaced values from lo to hi (their middle when count == 1): (count,)."""
    if count == 1:
        return np.array([(lo + hi) / 2])
    return np.linspace(lo, hi, count)


# ----------------------------------------------------------------------------- seat

@dataclasses.dataclass(frozen=True)
class _Seat:
    part: _Part
    width: float
    depth: float
    top_y: float  # what the back and the arms stand on
    underside_y: float  # what legs and columns push into
    leg_row_x: float | None  # slatted seats: |x| of the frame bars the legs must be under
    leg_row_width: float | None


def _build_seat(rng, plan: _Plan, underside_y: float, back_reach: float, pen: float) -> _Seat:
    """chair_seat centred on x = z = 0. A slatted seat has two seat_frame_bar rails along z
    (the legs go under them) carrying seat_surface_bar slats along x; the rearmost slat is
    deep enough (``back_reach`` from the rear edge, plus a margin) to carry the whole back."""
    width, depth = rng.uniform(0.55, 0.75), rng.uniform(0.48, 0.62)
    if plan.seat == "single_surface":
        thickness = rng.uniform(0.05, 0.13)
        slab = _leaf("seat_single_surface", (0.0, underside_y + thickness / 2, 0.0), (width, thickness, depth))
        part = _group("chair_seat", [_group("seat_surface", [slab])])
        return _Seat(part, width, depth, underside_y + thickness, underside_y, None, None)
    rail_t, rail_w = rng.uniform(0.04, 0.07), rng.uniform(0.06, 0.09)
    # Slats thick enough that what stands on them clears the rails below.
    slat_t = 2 * pen + MIN_CLEARANCE + rng.uniform(0.008, 0.02)
    rear_depth = back_reach + rng.uniform(0.01, 0.03)
    count = plan.seat_slats
    room = depth - rear_depth  # for the other count - 1 slats, at least 0.03 deep each
    gap = max(MIN_CLEARANCE, min(rng.uniform(MIN_CLEARANCE, 0.025), (room - 0.03 * (count - 1)) / (count - 1)))
    slat_d = (room - (count - 1) * gap) / (count - 1)
    row_x = width / 2 - rail_w / 2
    rails = [_leaf("seat_frame_bar", (s * row_x, underside_y + rail_t / 2, 0.0), (rail_w, rail_t, depth))
             for s in (-1.0, 1.0)]
    slat_y = underside_y + rail_t - pen + slat_t / 2
    slats = [_leaf("seat_surface_bar", (0.0, slat_y, -depth / 2 + rear_depth / 2), (width, slat_t, rear_depth))]
    slats += [_leaf("seat_surface_bar", (0.0, slat_y, depth / 2 - slat_d / 2 - i * (slat_d + gap)), (width, slat_t, slat_d))
              for i in reversed(range(count - 1))]
    part = _group("chair_seat", [_group("seat_surface", slats), _group("seat_frame", rails)])
    return _Seat(part, width, depth, underside_y + rail_t - pen + slat_t, underside_y, row_x, rail_w)


# ----------------------------------------------------------------------------- back and head

def _posts_and_top(width, height, depth, post_w, top_h, pen) -> list[_Part]:
    """Two back_frame_vertical_bar posts standing at local y = 0 and the top bar on them."""
    post_h = height - top_h + pen
    posts = [_leaf("back_frame_vertical_bar", (s * (width / 2 - post_w / 2), post_h / 2, 0.0),
                   (post_w, post_h, depth)) for s in (-1.0, 1.0)]
    top = _leaf("back_frame_horizontal_bar", (0.0, height - top_h / 2, 0.0), (width, top_h, depth))
    return posts + [top]


def _vertical_bars(label, span, count, bottom, top, depth, rng) -> list[_Part]:
    """``count`` bars spread over x in [-span/2, span/2], from y = bottom to top."""
    pitch = span / count
    bar_w = max(0.02, pitch * rng.uniform(0.3, 0.6))
    bar_w = min(bar_w, pitch - MIN_CLEARANCE)
    return [_leaf(label, (-span / 2 + pitch * (i + 0.5), (bottom + top) / 2, 0.0), (bar_w, top - bottom, depth))
            for i in range(count)]


def _ladder_back(rng, count, width, height, depth, post_w, top_h, pen, depth_of) -> list[_Part]:
    """A ladder: ``count`` back_surface_horizontal_bar slats and the top bar, each resting on two
    back_frame_vertical_bar segments that stand on the slat below (the first pair on the seat).
    Slats clamped between full-height posts would need glue: the clamping pushes the light
    posts apart further than friction at their ends can hold."""
    lo = height * rng.uniform(0.15, 0.3)
    top_bottom = height - top_h
    pitch = (top_bottom - lo) / count
    thinnest = 2 * pen + MIN_CLEARANCE + 0.003  # the segments above and below a slat stay apart
    bar_h = min(max(thinnest, pitch * rng.uniform(0.3, 0.6)), pitch - MIN_CLEARANCE)
    bar_d = depth_of(0.6, 1.0)
    bottoms = [lo + i * pitch for i in range(count)] + [top_bottom]
    heights = [bar_h] * count + [top_h]
    slats = [_leaf("back_surface_horizontal_bar", (0.0, b + bar_h / 2, 0.0), (width, bar_h, bar_d))
             for b in bottoms[:-1]]
    top = _leaf("back_frame_horizontal_bar", (0.0, height - top_h / 2, 0.0), (width, top_h, depth))
    segments = []
    for j, bottom in enumerate(bottoms):
        seg_lo = 0.0 if j == 0 else bottoms[j - 1] + heights[j - 1] - pen
        seg_hi = bottom + pen
        segments += [_leaf("back_frame_vertical_bar", (sx * (width / 2 - post_w / 2), (seg_lo + seg_hi) / 2, 0.0),
                           (post_w, seg_hi - seg_lo, bar_d)) for sx in (-1.0, 1.0)]
    return [_group("back_frame", segments + [top]), _group("back_surface", slats)]


def _build_back_local(rng, plan: _Plan, width, height, depth, pen, full_depth=False) -> list[_Part]:
    """chair_back's children in the back's frame: bottom at y = 0, depth centred on z = 0.
    Parts are ``depth`` deep or thinner; all exactly ``depth`` with ``full_depth``."""

    def depth_of(lo, hi):
        return depth if full_depth else depth * rng.uniform(lo, hi)

    top_h, post_w = rng.uniform(0.04, 0.09), rng.uniform(0.04, 0.07)
    if plan.back == "single_surface":
        panel = _leaf("back_single_surface", (0.0, height / 2, 0.0), (width, height, depth))
        return [_group("back_surface", [panel])]
    if plan.back == "vertical_bars":
        bars = _vertical_bars("back_surface_vertical_bar", width, plan.back_bars, 0.0, height - top_h + pen,
                              depth_of(0.6, 1.0), rng)
        # Outer bars reach the top bar's ends.
        top = _leaf("back_surface_horizontal_bar", (0.0, height - top_h / 2, 0.0), (width, top_h, depth))
        return [_group("back_surface", bars + [top])]
    if plan.back == "horizontal_bars":
        return _ladder_back(rng, plan.back_bars, width, height, depth, post_w, top_h, pen, depth_of)
    frame = _group("back_frame", _posts_and_top(width, height, depth, post_w, top_h, pen))
    inner = width - 2 * post_w
    bottom, top = 0.0, height - top_h + pen
    if plan.back_bars == 0:
        panel = _leaf("back_single_surface", (0.0, (bottom + top) / 2, 0.0),
                      (inner + 2 * pen, top - bottom, depth_of(0.3, 0.8)))
        return [frame, _group("back_surface", [panel])]
    # Bars between the posts, clear of them: spread over the inner span less a margin.
    span = inner - MIN_CLEARANCE
    bars = _vertical_bars("back_surface_vertical_bar", span, plan.back_bars, bottom, top,
                          depth_of(0.4, 0.9), rng)
    return [frame, _group("back_surface", bars)]


def _build_head_local(rng, plan: _Plan, back_width, back_depth, back_top, pen) -> _Part:
    """chair_head in the back's frame, resting on the back's top (local y = back_top)."""
    head_w, head_h = back_width * rng.uniform(0.4, 0.75), rng.uniform(0.12, 0.22)
    head_d = back_depth * rng.uniform(0.6, 1.0)
    count = plan.head_connectors
    if count == 0:
        rest = _leaf("headrest", (0.0, back_top - pen + head_h / 2, 0.0), (head_w, head_h, head_d))
        return _group("chair_head", [rest])
    conn_h, conn_d = rng.uniform(0.04, 0.1), head_d * rng.uniform(0.4, 0.8)
    margin = head_w * rng.uniform(0.02, 0.1)
    conn_w = rng.uniform(0.02, 0.04)
    if count > 1:  # keep the connectors MIN_CLEARANCE apart: shrink them, then the margin
        widest = (head_w - 2 * margin - (count - 1) * MIN_CLEARANCE) / count
        if widest < 0.02:
            margin = 0.005
            widest = (head_w - 2 * margin - (count - 1) * MIN_CLEARANCE) / count
        conn_w = max(0.02, min(conn_w, widest))
    xs = _spread(-head_w / 2 + margin + conn_w / 2, head_w / 2 - margin - conn_w / 2, count)
    conn_bottom = back_top - pen
    connectors = [_leaf("head_connector", (x, conn_bottom + conn_h / 2, 0.0), (conn_w, conn_h, conn_d)) for x in xs]
    rest_bottom = conn_bottom + conn_h - pen
    rest = _leaf("headrest", (0.0, rest_bottom + head_h / 2, 0.0), (head_w, head_h, head_d))
    return _group("chair_head", [rest] + connectors)


# ----------------------------------------------------------------------------- arms

def _build_arms(rng, plan: _Plan, seat: _Seat, back_front_z: float, pen) -> list[_Part]:
    """Two mirror-image chair_arm nodes (left, right) standing on the seat top."""
    bar_w, bar_d, bar_h = rng.uniform(0.03, 0.055), rng.uniform(0.03, 0.06), rng.uniform(0.18, 0.32)
    rail_t, rail_w = rng.uniform(0.03, 0.06), bar_w + rng.uniform(0.0, 0.04)
    x = seat.width / 2 - bar_w / 2 - rng.uniform(0.005, 0.03)
    rear = back_front_z + rng.uniform(0.02, 0.05)
    front = seat.depth / 2 - rng.uniform(0.0, 0.04)
    count = plan.arm_bars
    if count == 1:  # one bar under the rail's middle carries it
        zs = np.array([(rear + front) / 2])
    else:  # bars spread under the rail, on the seat, MIN_CLEARANCE apart
        lo = rear + rng.uniform(0.0, 0.02)
        hi = min(front, seat.depth / 2 - 0.005) - rng.uniform(0.0, 0.02)
        bar_d = max(0.02, min(bar_d, (hi - lo - (count - 1) * MIN_CLEARANCE) / count))
        zs = _spread(lo + bar_d / 2, hi - bar_d / 2, count)
    bar_bottom = seat.top_y - pen
    rail_bottom = bar_bottom + bar_h - pen
    arms = []
    for side in (-1.0, 1.0):
        rail = _leaf("arm_horizontal_bar", (side * x, rail_bottom + rail_t / 2, (rear + front) / 2),
                     (rail_w, rail_t, front - rear))
        bars = [_leaf("arm_near_vertical_bar", (side * x, bar_bottom + bar_h / 2, z), (bar_w, bar_h, bar_d))
                for z in zs]
        arms.append(_group("chair_arm", [rail] + bars))
    return arms


# ----------------------------------------------------------------------------- bases

def _standing_leg(top_x, top_z, underside_y, size_x, size_z, rot, pen, flush_top=True) -> np.ndarray:
    """A leg box whose lowest corner is at y = 0 and whose top face pushes into the plane
    y = underside_y by ``pen`` at its shallowest corner (``flush_top``) or only at its deepest
    one (the rest of a steep top face then misses the seat)."""
    up = rot[:, 1]
    spread = (abs(rot[1, 0]) * size_x + abs(rot[1, 2]) * size_z) / 2  # top face's half height range
    top_y = underside_y + pen + (spread if flush_top else -spread)
    length = (top_y - spread) / up[1]
    top = np.array([top_x, top_y, top_z])
    return _box(top - up * length / 2, (size_x, length, size_z), rot)


def _shortened(box: np.ndarray, lift: float) -> np.ndarray:
    """The leg with its bottom raised by ``lift`` (top kept)."""
    rot = _rotation_of(box)
    up = rot[:, 1]
    cut = lift / up[1]
    out = box.copy()
    out[0:3] = box[0:3] + up * cut / 2
    out[4] = box[4] - cut
    return out


def _bar_between(box_a, box_b, axis: int, y: float, thickness: float, pen: float) -> np.ndarray:
    """An axis-aligned bar along world ``axis`` (0 = x, 2 = z) at height y, clamped between the
    facing sides of two upright boxes and pushed into each by at least ``pen``."""
    other = 2 - axis

    def centre_at_height(box):
        rot = _rotation_of(box)
        return box[0:3] + rot[:, 1] * (y - box[1]) / rot[1, 1]

    p_a, p_b = centre_at_height(box_a), centre_at_height(box_b)
    toward = 1.0 if p_b[axis] > p_a[axis] else -1.0
    line = np.zeros(3)
    line[1], line[other] = y, (p_a[other] + p_b[other]) / 2

    def end(box, facing):
        rot = _rotation_of(box)
        k = max((0, 2), key=lambda i: abs(rot[axis, i]))
        normal = rot[:, k] * math.copysign(1.0, rot[axis, k] * facing)
        t = (box[3 + k] / 2 - (line - box[0:3]) @ normal) / normal[axis]
        slope = (thickness / 2) * (abs(normal[1]) + abs(normal[other])) / abs(normal[axis])
        return t - facing * (pen + slope)

    end_a, end_b = end(box_a, toward), end(box_b, -toward)
    center = line.copy()
    center[axis] = (end_a + end_b) / 2
    size = np.full(3, thickness)
    size[axis] = abs(end_b - end_a)
    return _box(center, size)


def _build_regular_base(rng, plan: _Plan, seat: _Seat, defects: frozenset[str], pen) -> _Part:
    """regular_leg_base: four legs under the seat's corners (order: (-x,-z), (-x,+z), (+x,-z),
    (+x,+z), as in the PartNet example) and the plan's stretchers."""
    leg_x = rng.uniform(0.04, 0.09)
    leg_z = leg_x if rng.random() < 0.6 else rng.uniform(0.04, 0.09)
    top_z = seat.depth / 2 - leg_z / 2 - rng.uniform(0.005, 0.04)
    if seat.leg_row_x is not None:
        leg_x = min(leg_x, seat.leg_row_width - 0.015)
        top_x = seat.leg_row_x
    else:
        top_x = seat.width / 2 - leg_x / 2 - rng.uniform(0.005, 0.04)
    tilted = "tilted_legs" in defects
    if tilted:  # all four lean the same way: the base racks
        lean, heading = math.radians(rng.uniform(25.0, 35.0)), rng.uniform(0.0, 2 * math.pi)
        slope_x, slope_z = math.tan(lean) * math.sin(heading), math.tan(lean) * math.cos(heading)
    else:  # splayed: the feet slightly outwards
        slope_x, slope_z = (math.tan(math.radians(rng.uniform(0.0, 2.5))) for _ in range(2))
    legs = []
    for sx, sz in ((-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)):
        if tilted:
            up = np.array([-slope_x, 1.0, -slope_z])
        else:
            up = np.array([-sx * slope_x, 1.0, -sz * slope_z])
        rot = _frame_from_up(up)
        legs.append(_standing_leg(sx * top_x, sz * top_z, seat.underside_y, leg_x, leg_z, rot, pen,
                                  flush_top=not tilted))
    if "short_leg" in defects:
        k = int(rng.integers(4))
        legs[k] = _shortened(legs[k], rng.uniform(0.04, 0.07))  # stretchers start above 0.09
    stretchers = _build_stretchers(rng, plan, legs, seat.underside_y, pen)
    return _group("regular_leg_base", [_Part("leg", box=b) for b in legs] + stretchers)


def _build_stretchers(rng, plan: _Plan, legs: list[np.ndarray], height: float, pen) -> list[_Part]:
    """bar_stretcher leaves between the legs (legs in _build_regular_base's order)."""
    if plan.stretchers == "none":
        return []
    thickness = rng.uniform(0.02, 0.04)
    if plan.stretchers == "h":
        y = height * rng.uniform(0.25, 0.45)
        sides = [_bar_between(legs[0], legs[1], 2, y, thickness, pen),
                 _bar_between(legs[2], legs[3], 2, y, thickness, pen)]
        middle = _bar_between(sides[0], sides[1], 0, y, thickness * rng.uniform(0.7, 1.0), pen)
        return [_Part("bar_stretcher", box=b) for b in sides + [middle]]
    levels = plan.stretcher_levels
    lo = height * rng.uniform(0.2, 0.3)
    hi = height * (0.45 if levels == 1 else 0.8)
    pitch = (hi - lo) / levels
    thickness = max(0.02, min(thickness, pitch / 2 - MIN_CLEARANCE))
    boxes = []
    for level in range(levels):
        y_x = lo + pitch * level + thickness / 2
        y_z = y_x + pitch / 2
        boxes += [_bar_between(legs[0], legs[1], 2, y_z, thickness, pen),
                  _bar_between(legs[2], legs[3], 2, y_z, thickness, pen)]
        if plan.stretchers == "box":
            boxes += [_bar_between(legs[0], legs[2], 0, y_x, thickness, pen),
                      _bar_between(legs[1], legs[3], 0, y_x, thickness, pen)]
    return [_Part("bar_stretcher", box=b) for b in boxes]


def _build_star_base(rng, plan: _Plan, center_x, center_z, underside_y, pen) -> _Part:
    """star_leg_base: a hub on the ground, a column on it up into the seat, n legs resting on
    the hub with their inner ends and on casters (stem on wheel) with their outer ends."""
    n = plan.star_legs
    yaw = rng.uniform(-0.2, 0.2)
    column_w = rng.uniform(0.06, 0.09)
    leg_w = min(rng.uniform(0.04, 0.065), 2 * math.tan(math.pi / n) * 0.06)
    leg_t, slope = rng.uniform(0.035, 0.06), math.radians(rng.uniform(0.0, 6.0))
    clearance = (MIN_CLEARANCE + 0.005) / (2 * math.sin(math.pi / n))  # radial margin for that gap
    r_in = max((leg_w / 2) / math.tan(math.pi / n) + clearance + rng.uniform(0.0, 0.01),
               column_w / math.sqrt(2) + MIN_CLEARANCE + rng.uniform(0.0, 0.01))
    hub_half = r_in + rng.uniform(0.025, 0.04)
    r_out = rng.uniform(0.32, 0.4)
    wheel_d, wheel_t = rng.uniform(0.05, 0.08), rng.uniform(0.025, 0.04)
    stem_h = 2 * pen + MIN_CLEARANCE + rng.uniform(0.01, 0.035)  # the wheel clears the leg
    stem_r, stem_t = rng.uniform(0.015, 0.03), min(rng.uniform(0.015, 0.03), wheel_t - 0.005)
    r_stem = r_out - stem_r / 2 - rng.uniform(0.005, 0.02)
    r_wheel = r_stem + rng.uniform(0.0, min(0.015, wheel_d / 2 - stem_r / 2 - 0.005))
    stem_bottom = wheel_d - pen
    stem_top = stem_bottom + stem_h
    # Leg underside: y = y_in - (r - r_in) tan(slope); pen into the stem top at its inner edge.
    y_in = stem_top - pen + (r_stem - stem_r / 2 - r_in) * math.tan(slope)
    hub_top = y_in + pen
    length = (r_out - r_in) / math.cos(slope)
    hub_center = np.array([center_x, 0.0, center_z])
    legs, casters = [], []
    for i in range(n):
        angle = yaw + 2 * math.pi * i / n
        d = _heading(angle)
        along = math.cos(slope) * d - math.sin(slope) * _UP
        normal = math.sin(slope) * d + math.cos(slope) * _UP
        rot = np.stack([along, normal, np.cross(along, normal)], axis=1)
        inner_bottom = hub_center + r_in * d + y_in * _UP
        legs.append(_leaf("leg", inner_bottom + along * length / 2 + normal * leg_t / 2, (length, leg_t, leg_w), rot))
        upright = np.stack([d, _UP, np.cross(d, _UP)], axis=1)
        stem = _leaf("caster_stem", hub_center + r_stem * d + (stem_bottom + stem_h / 2) * _UP,
                     (stem_r, stem_h, stem_t), upright)
        wheel = _leaf("wheel", hub_center + r_wheel * d + (wheel_d / 2) * _UP, (wheel_d, wheel_d, wheel_t), upright)
        casters.append(_group("caster", [wheel, stem]))
    hub_rot = _rot_y(yaw)
    hub = _leaf("central_support", (center_x, hub_top / 2, center_z), (2 * hub_half, hub_top, 2 * hub_half), hub_rot)
    column_bottom, column_top = hub_top - pen, underside_y + pen
    column = _leaf("central_support", (center_x, (column_bottom + column_top) / 2, center_z),
                   (column_w, column_top - column_bottom, column_w), hub_rot)
    return _group("star_leg_base", [column, hub, _group("star_leg_set", legs + casters)])


def _build_pedestal_base(rng, center_x, center_z, underside_y, pen) -> _Part:
    """pedestal_base: a flat foot on the ground and a column on it up into the seat."""
    foot_w = rng.uniform(0.35, 0.55)
    foot_d, foot_t = foot_w * rng.uniform(0.85, 1.0), rng.uniform(0.04, 0.06)
    rot = _rot_y(rng.uniform(0.0, math.pi / 4))
    column_w = rng.uniform(0.06, 0.12)
    foot = _leaf("pedestal", (center_x, foot_t / 2, center_z), (foot_w, foot_t, foot_d), rot)
    bottom, top = foot_t - pen, underside_y + pen
    column = _leaf("central_support", (center_x, (bottom + top) / 2, center_z), (column_w, top - bottom, column_w), rot)
    return _group("pedestal_base", [foot, column])


# ----------------------------------------------------------------------------- the chair

def _build_chair(rng: np.random.Generator, plan: _Plan, defects: frozenset[str]) -> _Part:
    """The chair as a part tree, ground at y = 0 before centring."""
    pen = rng.uniform(0.005, 0.009)
    back_h, back_d, back_margin = rng.uniform(0.68, 1.0), rng.uniform(0.05, 0.1), rng.uniform(0.005, 0.03)
    seat = _build_seat(rng, plan, rng.uniform(0.48, 0.62), back_margin + back_d, pen)
    back_w = seat.width * rng.uniform(0.85, 0.98)
    back_z = -seat.depth / 2 + back_margin + back_d / 2
    overhanging = "overhanging_back" in defects
    back_children = _build_back_local(rng, plan, back_w, back_h, back_d, pen, full_depth=overhanging)
    head = [_build_head_local(rng, plan, back_w, back_d, back_h, pen)] if plan.head else []
    # Tilt back about the bottom's centre; keep the stack's centre of mass over the footprint.
    com_height = _center_of_mass(back_children + head)[1]
    tilt = rng.uniform(0.0, min(math.radians(6.0), math.atan(0.25 * back_d / com_height)))
    rot = _rot_x(-tilt)
    origin = np.array([0.0, seat.top_y - pen - (back_d / 2) * math.sin(tilt), back_z])
    _transform_parts(back_children + head, rot, origin)
    back = _group("chair_back", back_children)

    arms = _build_arms(rng, plan, seat, back_z + back_d / 2, pen) if plan.arm_bars else []
    carried = [seat.part, back] + arms + head
    if plan.base == "regular_leg_base":
        base = _build_regular_base(rng, plan, seat, defects, pen)
    else:
        com_z = float(_center_of_mass(carried)[2])
        if plan.base == "star_leg_base":
            base = _build_star_base(rng, plan, 0.0, com_z, seat.underside_y, pen)
        else:
            base = _build_pedestal_base(rng, 0.0, com_z, seat.underside_y, pen)

    if overhanging:  # only a strip of the footprint stays on the seat
        over_seat = back_d * rng.uniform(0.12, 0.3)
        shift = (-seat.depth / 2 + over_seat - back_d / 2) - back_z
        _transform_parts([back] + head, np.eye(3), np.array([0.0, 0.0, shift]))
    if "hovering" in defects:
        lift = pen + rng.uniform(0.03, 0.08)  # out of its contact, then a visible gap
        if head:
            target = head[0].children[0]
        else:
            target = arms[int(rng.integers(2))].children[0]
        target.box = _moved(target.box, (0.0, lift, 0.0))

    root = _group("chair", [back, seat.part, _group("chair_base", [base])] + arms + head)
    boxes = np.stack([leaf.box for leaf in _leaves(root)])
    corners = _corners(boxes).reshape(-1, 3)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    _transform_parts([root], np.eye(3), np.array([0.0, -(lo[1] + hi[1]) / 2, -(lo[2] + hi[2]) / 2]))
    return root


# ----------------------------------------------------------------------------- edges

def _adjacency_edges(ranges: list[tuple[int, int]], touching: np.ndarray) -> list[Edge]:
    edges = []
    for a, b in itertools.combinations(range(len(ranges)), 2):
        if touching[ranges[a][0]:ranges[a][1], ranges[b][0]:ranges[b][1]].any():
            edges += [Edge(a, b, "ADJ"), Edge(b, a, "ADJ")]
    return edges


def _maps_onto(corners_a: np.ndarray, corners_b: np.ndarray, lin: np.ndarray, offset: np.ndarray) -> bool:
    """Whether ``x -> lin @ x + offset`` carries each box of corners_a (k, 8, 3) onto the
    matching box of corners_b (k, 8, 3), as corner sets."""
    mapped = corners_a @ lin.T + offset
    target = corners_b
    dist = np.linalg.norm(mapped[:, :, None, :] - target[:, None, :, :], axis=3)  # (k, 8, 8)
    return bool(dist.min(axis=2).max() < _SYM_TOL and dist.min(axis=1).max() < _SYM_TOL)


def _symmetry_params(kind: str, c_a: np.ndarray, c_b: np.ndarray, pivot_xz: np.ndarray):
    """``(params tuple, linear map (3, 3), offset (3,))`` of the a→b symmetry, or None."""
    delta = c_b - c_a
    if kind == "TRANS_SYM":
        return tuple(delta), np.eye(3), delta
    if kind == "REF_SYM":
        length = np.linalg.norm(delta)
        if length < 1e-9:
            return None
        normal, mid = delta / length, (c_a + c_b) / 2
        lin = np.eye(3) - 2 * np.outer(normal, normal)
        return tuple(mid) + tuple(normal), lin, 2 * (mid @ normal) * normal
    pivot = np.array([pivot_xz[0], c_a[1], pivot_xz[1]])
    ra, rb = (c_a - pivot)[[0, 2]], (c_b - pivot)[[0, 2]]
    if np.linalg.norm(ra) < 1e-9 or abs(np.linalg.norm(ra) - np.linalg.norm(rb)) > _SYM_TOL:
        return None
    angle = math.atan2(rb[0], rb[1]) - math.atan2(ra[0], ra[1])  # about +y (heading convention)
    angle = (angle + math.pi) % (2 * math.pi) - math.pi
    if abs(angle) < 1e-6:
        return None
    axis = _UP if angle > 0 else -_UP
    angle = abs(angle)
    lin = _axis_rotation(axis, angle)
    return tuple(pivot) + tuple(axis) + (angle,), lin, pivot - lin @ pivot


def _symmetry_edges(children: list[_Part], ranges: list[tuple[int, int]], boxes: np.ndarray,
                    corners: np.ndarray) -> list[Edge]:
    """Symmetry edges between same-label siblings with matching leaf labels, both directions.
    boxes (n_leaves, 12) and corners (n_leaves, 8, 3) of all leaves; ranges index them."""
    signature = [(c.label, tuple(leaf.label for leaf in _leaves(c))) for c in children]
    centers = [boxes[lo:hi, 0:3].mean(axis=0) for lo, hi in ranges]
    groups: dict[tuple, list[int]] = {}
    for i, sig in enumerate(signature):
        groups.setdefault(sig, []).append(i)
    holds: dict[tuple[int, int, str], tuple[float, ...]] = {}
    for members in groups.values():
        if len(members) < 2:
            continue
        pivot_xz = np.mean([centers[i] for i in members], axis=0)[[0, 2]]
        for a, b in itertools.combinations(members, 2):
            corners_a, corners_b = corners[ranges[a][0]:ranges[a][1]], corners[ranges[b][0]:ranges[b][1]]
            for kind in ("ROT_SYM", "TRANS_SYM", "REF_SYM"):
                found = _symmetry_params(kind, centers[a], centers[b], pivot_xz)
                if found is None or not _maps_onto(corners_a, corners_b, found[1], found[2]):
                    continue
                holds[(a, b, kind)] = found[0]
                holds[(b, a, kind)] = _symmetry_params(kind, centers[b], centers[a], pivot_xz)[0]
    return [Edge(a, b, kind, params=holds[(a, b, kind)])
            for a in range(len(children)) for b in range(len(children))
            for kind in ("ROT_SYM", "TRANS_SYM", "REF_SYM") if (a, b, kind) in holds]


def _to_node(root: _Part) -> Node:
    """The Node tree: depth-first pre-order ids from 0, edges between siblings."""
    boxes = np.stack([leaf.box for leaf in _leaves(root)])
    touching = pairwise_box_gaps(boxes) <= CONTACT_TOL
    corners = _corners(boxes)
    ids = itertools.count()

    def build(part: _Part, first_leaf: int) -> tuple[Node, int]:
        node_id = next(ids)
        if part.box is not None:
            return make_leaf(part.label, part.box, id=node_id), 1
        children, ranges, start = [], [], first_leaf
        for child in part.children:
            node, count = build(child, start)
            children.append(node)
            ranges.append((start, start + count))
            start += count
        edges = _adjacency_edges(ranges, touching) + _symmetry_edges(part.children, ranges, boxes, corners)
        points = corners[first_leaf:start].reshape(-1, 3)
        lo, hi = points.min(axis=0), points.max(axis=0)  # make_node's default box, computed once
        return make_node(part.label, children, edges, id=node_id, box=make_box((lo + hi) / 2, hi - lo)), \
            start - first_leaf

    return build(root, 0)[0]


# ----------------------------------------------------------------------------- public API

def check_defects(defects: Sequence[str]) -> frozenset[str]:
    """The defect names as a set; ``ValueError`` (one line) naming the valid ones otherwise."""
    if isinstance(defects, str):
        defects = (defects,)
    unknown = [d for d in defects if d not in DEFECTS]
    if unknown:
        raise ValueError(f"unknown defect {unknown[0]!r} (valid: {', '.join(DEFECTS)})")
    return frozenset(defects)


def generate_chair(rng: np.random.Generator, *, n_parts: int | None = None,
                   defects: tuple[str, ...] = ()) -> Node:
    """One procedural chair (see the module docstring) drawn from ``rng``.

    ``n_parts``: aim for about this many leaves (within ``N_PARTS_TOLERANCE``; targets in
    ``N_PARTS_RANGE``); nodes may then have more than MAX_CHILDREN children. ``defects``: names
    from ``DEFECTS`` that make the chair infeasible in the way each describes.
    """
    defect_set = check_defects(defects)
    if n_parts is None:
        plan = _natural_plan(rng, defect_set)
    else:
        if isinstance(n_parts, bool) or not isinstance(n_parts, (int, np.integer)):
            raise ValueError(f"n_parts must be an integer (got {n_parts!r})")
        if not N_PARTS_RANGE[0] <= n_parts <= N_PARTS_RANGE[1]:
            raise ValueError(f"n_parts must be between {N_PARTS_RANGE[0]} and {N_PARTS_RANGE[1]} (got {n_parts})")
        plan = _fitted_plan(rng, int(n_parts), defect_set)
    return _to_node(_build_chair(rng, plan, defect_set))


def shape_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of shape ``index`` of the dataset with ``seed``: independent of n."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def shape_id(seed: int, index: int) -> str:
    return f"chair-s{int(seed)}-{int(index):06d}"


def split_counts(n: int, splits: Sequence[float]) -> list[int]:
    """Shapes per split: proportional, every split with a positive fraction gets one if it can."""
    fractions = np.asarray(splits, float)
    if fractions.ndim != 1 or len(fractions) != len(SPLIT_NAMES) or np.any(fractions < 0) \
            or abs(fractions.sum() - 1.0) > 1e-6:
        raise ValueError(f"splits must be {len(SPLIT_NAMES)} non-negative fractions summing to 1 (got {tuple(splits)})")
    exact = fractions * n
    counts = np.floor(exact).astype(int)
    for i in np.argsort(-(exact - counts), kind="stable")[: n - counts.sum()]:
        counts[i] += 1
    for i in np.flatnonzero((fractions > 0) & (counts == 0)):
        donor = int(np.argmax(counts))
        if counts[donor] > 1:
            counts[donor] -= 1
            counts[i] += 1
    return [int(c) for c in counts]


def max_children(root: Node) -> int:
    """The largest number of children of any node."""
    return max([len(root.children)] + [max_children(c) for c in root.children])


def _write_lines(path: str, lines: Sequence[str]) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write("".join(f"{line}\n" for line in lines))
    os.replace(tmp, path)


def generate_dataset(out_dir: str | os.PathLike, n: int, seed: int = 0, defects: Sequence[str] = (),
                     n_parts: int | None = None, splits: Sequence[float] = DEFAULT_SPLITS,
                     on_shape: Callable[[str, Node], None] | None = None) -> list[str]:
    """Write ``n`` chairs and StructureNet's split lists into ``out_dir`` (created if needed).

    Shape ``i`` is ``generate_chair(shape_rng(seed, i), ...)`` saved as ``<shape_id>.json``, so
    it is the same whatever ``n``; files are byte-identical for the same arguments. Splits are
    consecutive runs of ids (``split_counts``). ``on_shape(id, node)`` is called after each
    shape is written. Returns the ids in order.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be a non-negative integer (got {n!r})")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer (got {seed!r})")
    counts = split_counts(n, splits)
    defects = tuple(sorted(check_defects(defects)))
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    ids, small = [], set()
    for index in range(n):
        sid = shape_id(seed, index)
        chair = generate_chair(shape_rng(seed, index), n_parts=n_parts, defects=defects)
        save_shape(chair, os.path.join(out_dir, f"{sid}.json"))
        ids.append(sid)
        if max_children(chair) <= MAX_CHILDREN:
            small.add(sid)
        if on_shape is not None:
            on_shape(sid, chair)
    start = 0
    for name, count in zip(SPLIT_NAMES, counts):
        members = ids[start:start + count]
        start += count
        _write_lines(os.path.join(out_dir, f"{name}.txt"), members)
        _write_lines(os.path.join(out_dir, f"{name}{SUBSET_SUFFIX}.txt"), [i for i in members if i in small])
    return ids
