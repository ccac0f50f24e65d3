"""Part builders: the leaf boxes and groups of a chair from its plan (seat, back, head rest,
arms, the three base types), feasible by construction unless a defect is asked for."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxstruct.frames import box_rotations
from jaxstruct.geometry.boxes import box_frames, corners as box_corners
from jaxstruct.data.synth.plan import Plan
from jaxstruct.shape import make_box

MIN_CLEARANCE = 0.015  # the smallest gap between parts that do not touch
UP = np.array([0.0, 1.0, 0.0])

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


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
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


def _moved(box: np.ndarray, offset) -> np.ndarray:
    out = box.copy()
    out[0:3] += np.asarray(offset, float)
    return out


def _transformed(box: np.ndarray, rot: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The box moved rigidly: ``x -> rot @ x + offset``."""
    return make_box(rot @ box[0:3] + offset, box[3:6], rot @ box[6:9], rot @ box[9:12])


# ----------------------------------------------------------------------------- part trees

@dataclasses.dataclass
class Part:
    """A node under construction: leaves hold a box (12,), inner nodes children."""

    label: str
    box: np.ndarray | None = None
    children: list["Part"] = dataclasses.field(default_factory=list)


def _leaf(label: str, center, size, rot: np.ndarray | None = None) -> Part:
    return Part(label, box=_box(center, size, rot))


def _group(label: str, children: list[Part]) -> Part:
    return Part(label, children=children)


def part_leaves(part: Part) -> list[Part]:
    if part.box is not None:
        return [part]
    return [leaf for child in part.children for leaf in part_leaves(child)]


def _transform_parts(parts: list[Part], rot: np.ndarray, offset: np.ndarray) -> None:
    for part in parts:
        for leaf in part_leaves(part):
            leaf.box = _transformed(leaf.box, rot, offset)


def _center_of_mass(parts: list[Part]) -> np.ndarray:
    """Volume-weighted mean of the leaf centres (3,)."""
    boxes = np.stack([leaf.box for part in parts for leaf in part_leaves(part)])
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
    part: Part
    width: float
    depth: float
    top_y: float  # what the back and the arms stand on
    underside_y: float  # what legs and columns push into
    leg_row_x: float | None  # slatted seats: |x| of the frame bars the legs must be under
    leg_row_width: float | None


def _build_seat(rng, plan: Plan, underside_y: float, back_reach: float, pen: float) -> _Seat:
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

def _posts_and_top(width, height, depth, post_w, top_h, pen) -> list[Part]:
    """Two back_frame_vertical_bar posts standing at local y = 0 and the top bar on them."""
    post_h = height - top_h + pen
    posts = [_leaf("back_frame_vertical_bar", (s * (width / 2 - post_w / 2), post_h / 2, 0.0),
                   (post_w, post_h, depth)) for s in (-1.0, 1.0)]
    top = _leaf("back_frame_horizontal_bar", (0.0, height - top_h / 2, 0.0), (width, top_h, depth))
    return posts + [top]


def _vertical_bars(label, span, count, bottom, top, depth, rng) -> list[Part]:
    """``count`` bars spread over x in [-span/2, span/2], from y = bottom to top."""
    pitch = span / count
    bar_w = max(0.02, pitch * rng.uniform(0.3, 0.6))
    bar_w = min(bar_w, pitch - MIN_CLEARANCE)
    return [_leaf(label, (-span / 2 + pitch * (i + 0.5), (bottom + top) / 2, 0.0), (bar_w, top - bottom, depth))
            for i in range(count)]


def _ladder_back(rng, count, width, height, depth, post_w, top_h, pen, depth_of) -> list[Part]:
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


def _build_back_local(rng, plan: Plan, width, height, depth, pen, full_depth=False) -> list[Part]:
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


def _build_head_local(rng, plan: Plan, back_width, back_depth, back_top, pen) -> Part:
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

def _build_arms(rng, plan: Plan, seat: _Seat, back_front_z: float, pen) -> list[Part]:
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
    rot = box_rotations(box)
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
        rot = box_rotations(box)
        return box[0:3] + rot[:, 1] * (y - box[1]) / rot[1, 1]

    p_a, p_b = centre_at_height(box_a), centre_at_height(box_b)
    toward = 1.0 if p_b[axis] > p_a[axis] else -1.0
    line = np.zeros(3)
    line[1], line[other] = y, (p_a[other] + p_b[other]) / 2

    def end(box, facing):
        rot = box_rotations(box)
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


def _build_regular_base(rng, plan: Plan, seat: _Seat, defects: frozenset[str], pen) -> Part:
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
    return _group("regular_leg_base", [Part("leg", box=b) for b in legs] + stretchers)


def _build_stretchers(rng, plan: Plan, legs: list[np.ndarray], height: float, pen) -> list[Part]:
    """bar_stretcher leaves between the legs (legs in _build_regular_base's order)."""
    if plan.stretchers == "none":
        return []
    thickness = rng.uniform(0.02, 0.04)
    if plan.stretchers == "h":
        y = height * rng.uniform(0.25, 0.45)
        sides = [_bar_between(legs[0], legs[1], 2, y, thickness, pen),
                 _bar_between(legs[2], legs[3], 2, y, thickness, pen)]
        middle = _bar_between(sides[0], sides[1], 0, y, thickness * rng.uniform(0.7, 1.0), pen)
        return [Part("bar_stretcher", box=b) for b in sides + [middle]]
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
    return [Part("bar_stretcher", box=b) for b in boxes]


def _build_star_base(rng, plan: Plan, center_x, center_z, underside_y, pen) -> Part:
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
        along = math.cos(slope) * d - math.sin(slope) * UP
        normal = math.sin(slope) * d + math.cos(slope) * UP
        rot = np.stack([along, normal, np.cross(along, normal)], axis=1)
        inner_bottom = hub_center + r_in * d + y_in * UP
        legs.append(_leaf("leg", inner_bottom + along * length / 2 + normal * leg_t / 2, (length, leg_t, leg_w), rot))
        upright = np.stack([d, UP, np.cross(d, UP)], axis=1)
        stem = _leaf("caster_stem", hub_center + r_stem * d + (stem_bottom + stem_h / 2) * UP,
                     (stem_r, stem_h, stem_t), upright)
        wheel = _leaf("wheel", hub_center + r_wheel * d + (wheel_d / 2) * UP, (wheel_d, wheel_d, wheel_t), upright)
        casters.append(_group("caster", [wheel, stem]))
    hub_rot = _rot_y(yaw)
    hub = _leaf("central_support", (center_x, hub_top / 2, center_z), (2 * hub_half, hub_top, 2 * hub_half), hub_rot)
    column_bottom, column_top = hub_top - pen, underside_y + pen
    column = _leaf("central_support", (center_x, (column_bottom + column_top) / 2, center_z),
                   (column_w, column_top - column_bottom, column_w), hub_rot)
    return _group("star_leg_base", [column, hub, _group("star_leg_set", legs + casters)])


def _build_pedestal_base(rng, center_x, center_z, underside_y, pen) -> Part:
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

def build_chair(rng: np.random.Generator, plan: Plan, defects: frozenset[str]) -> Part:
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
    boxes = np.stack([leaf.box for leaf in part_leaves(root)])
    corners = box_corners(box_frames(boxes)).reshape(-1, 3)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    _transform_parts([root], np.eye(3), np.array([0.0, -(lo[1] + hi[1]) / 2, -(lo[2] + hi[2]) / 2]))
    return root
