"""Structure plans: which parts a procedural chair has (back, seat, base and stretcher types,
bar counts, arms, head rest), drawn like PartNet's chairs or fitted to a leaf-count target."""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

DEFECTS = ("hovering", "short_leg", "overhanging_back", "tilted_legs")
BACK_TYPES = ("single_surface", "vertical_bars", "horizontal_bars", "frame")
SEAT_TYPES = ("single_surface", "slats")
BASE_TYPES = ("regular_leg_base", "star_leg_base", "pedestal_base")
STRETCHER_LAYOUTS = ("none", "sides", "h", "box")
MAX_CHILDREN = 10  # StructureNet's --max_child_num
N_PARTS_RANGE = (4, 64)  # n_parts targets generate_chair accepts
N_PARTS_TOLERANCE = 0.2  # leaf counts land within this fraction of the target

@dataclasses.dataclass(frozen=True)
class Plan:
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


def natural_plan(rng: np.random.Generator, defects: frozenset[str]) -> Plan:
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
    return Plan(back=back, back_bars=back_bars, seat=seat, seat_slats=seat_slats, base=base,
                 stretchers=stretchers, stretcher_levels=1, star_legs=5, arm_bars=arm_bars,
                 head=head, head_connectors=head_connectors)


def _plan_allowed(plan: Plan, defects: frozenset[str]) -> bool:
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


def _plan_steps(plan: Plan) -> list[Plan]:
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


def fitted_plan(rng: np.random.Generator, target: int, defects: frozenset[str]) -> Plan:
    """A plan whose leaf count is as close to ``target`` as a random descent gets."""
    best, best_miss = None, None
    for _ in range(40):
        plan = natural_plan(rng, defects)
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
