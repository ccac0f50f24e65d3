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

Modules: ``plan`` (which parts a chair has), ``parts`` (the part builders), ``edges`` (sibling
edges and the ``Node`` tree), ``chair`` (one chair), ``writer`` (a dataset on disk).

Dataset layout (StructureNet's ``chair_hier/``, from its ``data/partnetdata/README.md`` and
``code/scripts/*.sh``)
    ``<id>.json`` per shape; ``train.txt``, ``val.txt``, ``test.txt`` (one id a line) and
    ``train_no_other_less_than_10_parts.txt`` (etc.: the shapes whose nodes all have at most 10
    children; every synthetic part is labelled, so there is no "other").
"""


from jaxstruct.data.synth.chair import check_defects, generate_chair
from jaxstruct.data.synth.edges import CONTACT_TOL, leaf_contacts, pairwise_box_gaps
from jaxstruct.data.synth.parts import MIN_CLEARANCE
from jaxstruct.data.synth.plan import (BACK_TYPES, BASE_TYPES, DEFECTS, MAX_CHILDREN, N_PARTS_RANGE,
                                       N_PARTS_TOLERANCE, SEAT_TYPES, STRETCHER_LAYOUTS)
from jaxstruct.data.synth.writer import (DEFAULT_SPLITS, SPLIT_NAMES, SUBSET_SUFFIX, generate_dataset,
                                         max_children, shape_id, shape_rng, split_counts)

__all__ = ["BACK_TYPES", "BASE_TYPES", "CONTACT_TOL", "DEFAULT_SPLITS", "DEFECTS", "MAX_CHILDREN",
           "MIN_CLEARANCE", "N_PARTS_RANGE", "N_PARTS_TOLERANCE", "SEAT_TYPES", "SPLIT_NAMES",
           "STRETCHER_LAYOUTS", "SUBSET_SUFFIX", "check_defects", "generate_chair", "generate_dataset",
           "leaf_contacts", "max_children", "pairwise_box_gaps", "shape_id", "shape_rng", "split_counts"]
