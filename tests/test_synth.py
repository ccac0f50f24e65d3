"""The procedural chair generator (jaxstruct.data.synth), its data directory and `jaxstruct data synth`."""

from __future__ import annotations

import collections
import filecmp
import math
import os
from pathlib import Path

import numpy as np
import pytest

import jaxstruct.cli as cli
from jaxstruct.data import synth
from jaxstruct.data.dataset import load_split, read_split
from jaxstruct.geometry.boxes import box_frames, corners
from jaxstruct.io import ShapeError, dumps_shape, load_shape, loads_shape, save_shape
from jaxstruct.shape import box_frame, iter_leaves, iter_nodes, leaf_boxes, leaf_labels

SEMANTICS = Path(synth.__file__).parent.parent / "chair_part_semantics.txt"
N_SEEDS = 50
GROUND_LABELS = {"leg", "wheel", "pedestal"}  # a regular base's legs; star legs have casters


def _semantics() -> dict[str, str]:
    """full path -> kind (leaf / subcomponents / subtypes)."""
    rows = [line.split() for line in SEMANTICS.read_text().splitlines() if line.strip()]
    return {path: kind for _, path, kind in rows}


def _natural(seed: int):
    return synth.generate_chair(np.random.default_rng(seed))


@pytest.fixture(scope="module")
def chairs():
    return [_natural(s) for s in range(N_SEEDS)]


@pytest.fixture(scope="module")
def fitted():
    return {t: [synth.generate_chair(np.random.default_rng(s), n_parts=t) for s in range(6)]
            for t in (8, 16, 32, 64)}


@pytest.fixture(scope="module")
def defective():
    return {d: [synth.generate_chair(np.random.default_rng(s), defects=(d,)) for s in range(12)]
            for d in synth.DEFECTS}


def _all_feasible(chairs, fitted):
    return list(chairs) + [c for group in fitted.values() for c in group]


def _child(node, label):
    return next(c for c in node.children if c.label == label)


def _base_type(chair) -> str:
    return _child(chair, "chair_base").children[0].label


def _back_type(chair) -> str:
    back = _child(chair, "chair_back")
    labels = {n.label for _, n in iter_nodes(back)}
    if "back_frame" not in labels:
        return "vertical_bars" if "back_surface_vertical_bar" in labels else "single_surface"
    return "horizontal_bars" if "back_surface_horizontal_bar" in labels else "frame"


def _corners(boxes) -> np.ndarray:
    """Corners of boxes (n, 12): (n, 8, 3)."""
    return corners(box_frames(boxes))


def _lowest(box) -> float:
    return float(_corners(box)[0, :, 1].min())


def _ground_leaves(chair):
    """(path, lowest y) of the leaves that must stand on the ground."""
    out = []
    for path, node in iter_nodes(chair):
        if node.is_leaf and node.label in GROUND_LABELS and "star_leg_set/leg" not in _plain(path):
            out.append((path, _lowest(node.box)))
    return out


def _plain(path: str) -> str:
    """``chair/chair_base[2]/leg[0]`` -> ``chair/chair_base/leg``."""
    return "/".join(part.split("[")[0] for part in path.split("/"))


def _is_connected(adjacent: np.ndarray) -> bool:
    seen, todo = {0}, [0]
    while todo:
        i = todo.pop()
        for j in np.flatnonzero(adjacent[i]):
            if j not in seen:
                seen.add(int(j))
                todo.append(int(j))
    return len(seen) == len(adjacent)


def _volume_com(boxes) -> np.ndarray:
    volumes = np.prod(boxes[:, 3:6], axis=1)
    return volumes @ boxes[:, 0:3] / volumes.sum()


def _inside_hull(point, points) -> bool:
    """Whether a 2-D point (2,) lies inside the convex hull of points (k, 2) (monotone chain)."""
    pts = sorted(map(tuple, np.round(points, 12)))

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and cross(np.subtract(out[-1], out[-2]), np.subtract(p, out[-2])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    hull = np.array(half(pts) + half(pts[::-1]))  # counter-clockwise
    edges = np.roll(hull, -1, axis=0) - hull
    return bool(np.all(cross(edges, point - hull) > 0))


# ----------------------------------------------------------------------------- determinism, I/O

def test_same_seed_same_bytes_and_shape_i_independent_of_n(tmp_path):
    a = synth.generate_dataset(tmp_path / "a", 5, seed=7)
    b = synth.generate_dataset(tmp_path / "b", 5, seed=7)
    c = synth.generate_dataset(tmp_path / "c", 3, seed=7)
    assert a == b and c == a[:3]
    names = sorted(os.listdir(tmp_path / "a"))
    match, mismatch, errors = filecmp.cmpfiles(tmp_path / "a", tmp_path / "b", names, shallow=False)
    assert not mismatch and not errors
    for sid in c:
        assert (tmp_path / "a" / f"{sid}.json").read_bytes() == (tmp_path / "c" / f"{sid}.json").read_bytes()


def test_different_seeds_give_different_shapes(tmp_path):
    texts = {dumps_shape(_natural(s)) for s in range(10)}
    assert len(texts) == 10
    a = synth.generate_dataset(tmp_path / "a", 2, seed=0)
    b = synth.generate_dataset(tmp_path / "b", 2, seed=1)
    assert (tmp_path / "a" / f"{a[0]}.json").read_bytes() != (tmp_path / "b" / f"{b[0]}.json").read_bytes()


def test_round_trip_through_io(tmp_path, chairs, fitted, defective):
    everything = _all_feasible(chairs, fitted) + [c for g in defective.values() for c in g]
    for k, chair in enumerate(everything):
        text = dumps_shape(chair)
        assert dumps_shape(loads_shape(text)) == text
        path = tmp_path / f"{k}.json"
        save_shape(chair, path)
        loaded = load_shape(path)
        assert dumps_shape(loaded) == text
        np.testing.assert_array_equal(leaf_boxes(loaded), leaf_boxes(chair))


def test_leaves_have_no_children_key_and_ids_count_depth_first(chairs):
    for chair in chairs[:10]:
        nodes = [n for _, n in iter_nodes(chair)]
        assert [n.id for n in nodes] == list(range(len(nodes)))
        assert all(not n.has_children_key for n in nodes if n.is_leaf)  # StructureNet: leaf = no "children"


# ----------------------------------------------------------------------------- structure

def test_labels_and_paths_follow_the_semantics_file(chairs, fitted, defective):
    kinds = _semantics()
    for chair in _all_feasible(chairs, fitted) + [c for g in defective.values() for c in g]:
        assert chair.label == "chair"
        for path, node in iter_nodes(chair):
            plain = _plain(path)
            assert plain in kinds, plain
            assert (kinds[plain] == "leaf") == node.is_leaf, plain


def test_natural_chairs_respect_structurenet_child_limit(chairs):
    assert max(synth.max_children(c) for c in chairs) <= synth.MAX_CHILDREN
    counts = [len(leaf_labels(c)) for c in chairs]
    assert 4 <= min(counts) and max(counts) <= 40 and 8 <= np.mean(counts) <= 25


@pytest.mark.parametrize("target", [8, 16, 32, 64])
def test_n_parts_targets_land_within_tolerance(fitted, target):
    for chair in fitted[target]:
        assert abs(len(leaf_labels(chair)) - target) <= synth.N_PARTS_TOLERANCE * target


def test_n_parts_outside_range_is_rejected():
    with pytest.raises(ValueError, match="n_parts"):
        synth.generate_chair(np.random.default_rng(0), n_parts=2)
    with pytest.raises(ValueError, match="n_parts"):
        synth.generate_chair(np.random.default_rng(0), n_parts=500)


def test_all_base_back_and_seat_types_occur(chairs):
    bases = collections.Counter(_base_type(c) for c in chairs)
    backs = collections.Counter(_back_type(c) for c in chairs)
    assert set(bases) == set(synth.BASE_TYPES)
    assert set(backs) == set(synth.BACK_TYPES)
    labels = {n.label for c in chairs for _, n in iter_nodes(c)}
    assert {"seat_surface_bar", "bar_stretcher", "chair_arm", "chair_head", "head_connector",
            "wheel", "caster_stem"} <= labels
    star = next(c for c in chairs if _base_type(c) == "star_leg_base")
    star_set = _child(_child(_child(star, "chair_base"), "star_leg_base"), "star_leg_set")
    assert collections.Counter(c.label for c in star_set.children) == {"leg": 5, "caster": 5}


# ----------------------------------------------------------------------------- feasibility by construction

def test_ground_parts_end_at_one_height(chairs, fitted):
    for chair in _all_feasible(chairs, fitted):
        lowest = leaf_boxes(chair)
        shape_lowest = _corners(lowest)[..., 1].min()
        ground = _ground_leaves(chair)
        assert ground
        for path, y in ground:
            assert abs(y - shape_lowest) < 1e-12, path
        # nothing else is near the ground, except a star base's hub
        for path, node in iter_nodes(chair):
            if node.is_leaf and all(path != p for p, _ in ground):
                near = _lowest(node.box) < shape_lowest + 0.03
                assert not near or _plain(path).endswith("star_leg_base/central_support"), path


def test_contacts_connect_every_part_and_nothing_nearly_touches(chairs, fitted):
    for chair in _all_feasible(chairs, fitted):
        boxes = leaf_boxes(chair)
        gaps = synth.pairwise_box_gaps(boxes)
        pairs = gaps[np.triu_indices(len(boxes), 1)]
        assert not np.any((pairs > -1e-3) & (pairs < synth.MIN_CLEARANCE * 0.999))  # touch or clearly apart
        assert pairs.min() > -0.03  # contacts penetrate slightly
        assert _is_connected(synth.leaf_contacts(chair))


def test_centre_of_mass_over_the_ground_support(chairs, fitted):
    for chair in _all_feasible(chairs, fitted):
        boxes = leaf_boxes(chair)
        corners = _corners(boxes).reshape(-1, 3)
        footprint = corners[corners[:, 1] < corners[:, 1].min() + 1e-9][:, [0, 2]]
        assert _inside_hull(_volume_com(boxes)[[0, 2]], footprint)


def test_back_rests_on_the_seat_with_its_mass_over_it(chairs):
    for chair in chairs:
        back = np.stack([n.box for n in iter_leaves(_child(chair, "chair_back"))])
        head = [n.box for c in chair.children if c.label == "chair_head" for n in iter_leaves(c)]
        stack = np.concatenate([back, np.array(head).reshape(-1, 12)])
        seat = np.stack([n.box for n in iter_leaves(_child(chair, "chair_seat"))])
        seat_rear = _corners(seat)[..., 2].min()
        bottom = _corners(back)
        low = bottom[..., 1].min()
        foot = bottom.reshape(-1, 3)
        foot = foot[foot[:, 1] < low + 0.02]
        com_z = _volume_com(stack)[2]
        assert seat_rear < foot[:, 2].min() and foot[:, 2].min() < com_z < foot[:, 2].max()


def test_column_under_the_mass_it_carries(chairs):
    for chair in chairs:
        if _base_type(chair) == "regular_leg_base":
            continue
        base = _child(_child(chair, "chair_base"), _base_type(chair))
        column = next(n for n in base.children if n.label == "central_support").box
        carried = np.stack([n.box for c in chair.children if c.label != "chair_base" for n in iter_leaves(c)])
        offset = _volume_com(carried)[[0, 2]] - column[[0, 2]]
        assert np.all(np.abs(offset) < 1e-9)


# ----------------------------------------------------------------------------- defects

def test_unknown_defect_is_a_value_error_listing_valid_names():
    with pytest.raises(ValueError) as info:
        synth.generate_chair(np.random.default_rng(0), defects=("wobbly",))
    message = str(info.value)
    assert "wobbly" in message and all(d in message for d in synth.DEFECTS) and "\n" not in message


def test_hovering_lifts_a_part_clear_of_everything(defective):
    for seed, chair in enumerate(defective["hovering"]):
        boxes, labels = leaf_boxes(chair), leaf_labels(chair)
        gaps = synth.pairwise_box_gaps(boxes)
        np.fill_diagonal(gaps, np.inf)
        clear = [i for i in range(len(boxes)) if gaps[i].min() > 0]
        assert len(clear) == 1 and labels[clear[0]] in ("headrest", "arm_horizontal_bar")
        assert gaps[clear[0]].min() > synth.MIN_CLEARANCE
        assert not _is_connected(synth.leaf_contacts(chair))
        natural = _natural(seed)
        if any(c.label in ("chair_head", "chair_arm") for c in natural.children):  # same draws up to the lift
            before, after = leaf_boxes(natural), boxes.copy()
            for b in (before, after):  # both standing on y = 0 (centring moves whole chairs)
                b[:, 1] -= _corners(b)[..., 1].min()
            moved = np.abs(after - before).max(axis=1) > 1e-9
            assert np.flatnonzero(moved).tolist() == clear
            lift = after[clear[0]] - before[clear[0]]
            assert lift[1] > 0.03 and np.abs(np.delete(lift, 1)).max() < 1e-9


def test_short_leg_misses_the_ground(defective):
    for chair in defective["short_leg"]:
        assert _base_type(chair) == "regular_leg_base"
        lowest = [y for _, y in _ground_leaves(chair)]
        floor = min(lowest)
        short = [y for y in lowest if y > floor + 1e-9]
        assert len(lowest) == 4 and len(short) == 1 and short[0] > floor + 0.035


def test_overhanging_back_tips_behind_the_seat(defective):
    for chair in defective["overhanging_back"]:
        back = np.stack([n.box for n in iter_leaves(_child(chair, "chair_back"))])
        seat = np.stack([n.box for n in iter_leaves(_child(chair, "chair_seat"))])
        seat_rear = _corners(seat)[..., 2].min()
        assert _volume_com(back)[2] < seat_rear - 0.005  # centre of mass behind the seat
        assert (synth.pairwise_box_gaps(np.concatenate([back, seat]))[:len(back), len(back):] < 0).any()
        assert _is_connected(synth.leaf_contacts(chair))


def test_tilted_legs_lean_25_to_35_degrees(defective):
    for chair in defective["tilted_legs"]:
        legs = [n.box for n in iter_leaves(_child(chair, "chair_base")) if n.label == "leg"]
        assert len(legs) == 4
        for box in legs:
            up = box_frame(box)[2][:, 1]
            assert 25 - 1e-6 <= math.degrees(math.acos(up[1])) <= 35 + 1e-6
        lowest = [y for _, y in _ground_leaves(chair)]
        assert max(lowest) - min(lowest) < 1e-12


def test_feasible_chairs_need_no_tension_and_defects_do(chairs, defective):
    """The project's host force model (Whiting et al.), solved as an LP: minimum total tension."""
    import scipy.optimize as scipy_optimize

    from jaxstruct.geometry import interfaces
    from jaxstruct.physics import reference

    def least_tension(chair):
        boxes = leaf_boxes(chair)
        found = interfaces.compute_interfaces(boxes)
        if not found.grounded.all():
            return math.inf
        frames = box_frames(boxes)
        axes = np.concatenate([frames.axes, np.eye(3)[None]])
        v = found.vert_iface
        normals = found.sign[v][:, None] * axes[found.owner[v], :, found.axis[v]]
        system = reference.make_force_system(found.vertices, normals, found.part_a[v], found.part_b[v],
                                             frames.centers, frames.volumes)
        matrix = (reference.equilibrium_matrix(system) @ reference.generator_map(system.n_vertices)).toarray()
        cost = np.zeros(matrix.shape[1])
        cost[4::5] = 1.0  # the tension column of each vertex
        result = scipy_optimize.linprog(cost, A_eq=matrix, b_eq=-reference.weight_vector(system),
                                        bounds=(0, None), method="highs")
        return result.fun / frames.volumes.sum() if result.status == 0 else math.inf

    for chair in chairs[:12]:
        assert least_tension(chair) < 1e-9
    for name, group in defective.items():
        for chair in group[:3]:
            assert least_tension(chair) > 1e-3, name


# ----------------------------------------------------------------------------- edges

def test_edges_reference_children_adj_both_ways_and_match_contacts(chairs, fitted):
    sizes = {"ADJ": 0, "TRANS_SYM": 3, "REF_SYM": 6, "ROT_SYM": 7}
    for chair in _all_feasible(chairs, fitted)[:30]:
        touching = synth.leaf_contacts(chair)
        leaf_index = {id(n): i for i, n in enumerate(iter_leaves(chair))}
        for _, node in iter_nodes(chair):
            if node.is_leaf:
                continue
            ranges = [[leaf_index[id(x)] for x in iter_leaves(c)] for c in node.children]
            pairs = collections.Counter()
            for e in node.edges:
                assert 0 <= e.part_a < len(node.children) and 0 <= e.part_b < len(node.children)
                assert e.part_a != e.part_b and len(e.params) == sizes[e.type]
                pairs[(e.part_a, e.part_b, e.type)] += 1
            assert all(v == 1 for v in pairs.values())
            for (a, b, kind) in pairs:
                assert (b, a, kind) in pairs  # every edge in both directions
            for a in range(len(node.children)):
                for b in range(len(node.children)):
                    if a != b:
                        assert ((a, b, "ADJ") in pairs) == bool(touching[np.ix_(ranges[a], ranges[b])].any())


def test_symmetry_params_follow_structurenet(chairs):
    seen = collections.Counter()
    for chair in chairs:
        for _, node in iter_nodes(chair):
            for e in node.edges:
                if e.type == "ADJ":
                    continue
                a, b = node.children[e.part_a], node.children[e.part_b]
                assert a.label == b.label
                ca = np.mean([x.box[0:3] for x in iter_leaves(a)], axis=0)
                cb = np.mean([x.box[0:3] for x in iter_leaves(b)], axis=0)
                p = np.array(e.params)
                if e.type == "TRANS_SYM":
                    np.testing.assert_allclose(p, cb - ca, atol=1e-12)
                elif e.type == "REF_SYM":
                    np.testing.assert_allclose(p[0:3], (ca + cb) / 2, atol=1e-12)
                    np.testing.assert_allclose(p[3:6], (cb - ca) / np.linalg.norm(cb - ca), atol=1e-12)
                else:
                    pivot, axis, angle = p[0:3], p[3:6], p[6]
                    assert abs(np.linalg.norm(axis) - 1) < 1e-12 and 0 < angle <= math.pi + 1e-12
                    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
                    rot = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k
                    np.testing.assert_allclose(rot @ (ca - pivot) + pivot, cb, atol=1e-9)
                seen[(node.label, e.type)] += 1
    assert seen[("regular_leg_base", "REF_SYM")] and seen[("regular_leg_base", "ROT_SYM")]
    assert seen[("star_leg_set", "ROT_SYM")] and seen[("chair", "REF_SYM")]  # star legs, arms


# ----------------------------------------------------------------------------- dataset layout

def test_dataset_layout_and_splits(tmp_path):
    ids = synth.generate_dataset(tmp_path, 10, seed=3)
    files = set(os.listdir(tmp_path))
    splits = [f"{name}{suffix}.txt" for name in synth.SPLIT_NAMES for suffix in ("", synth.SUBSET_SUFFIX)]
    assert files == {f"{i}.json" for i in ids} | set(splits)
    parts = [read_split(tmp_path, name) for name in synth.SPLIT_NAMES]
    assert [len(p) for p in parts] == [8, 1, 1] and sum(parts, []) == ids
    assert read_split(tmp_path, "train") == read_split(tmp_path, "train.txt")
    assert read_split(tmp_path, "train_no_other_less_than_10_parts") == parts[0]  # natural chairs all fit
    loaded = load_split(tmp_path, "val")
    assert [dumps_shape(c) for c in loaded] == [(tmp_path / f"{ids[8]}.json").read_text()]


def test_large_chairs_are_left_out_of_the_structurenet_subset(tmp_path):
    ids = synth.generate_dataset(tmp_path, 3, seed=0, n_parts=64)
    subset = sum((read_split(tmp_path, f"{n}{synth.SUBSET_SUFFIX}") for n in synth.SPLIT_NAMES), [])
    big = [i for i in ids if synth.max_children(load_shape(tmp_path / f"{i}.json")) > synth.MAX_CHILDREN]
    assert big and not set(big) & set(subset)


def test_split_counts_give_every_split_a_shape():
    assert synth.split_counts(3, (0.8, 0.1, 0.1)) == [1, 1, 1]
    assert synth.split_counts(4000, (0.8, 0.1, 0.1)) == [3200, 400, 400]
    assert synth.split_counts(7, (1.0, 0.0, 0.0)) == [7, 0, 0]
    with pytest.raises(ValueError, match="splits"):
        synth.split_counts(10, (0.5, 0.1, 0.1))


def test_split_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError) as info:
        read_split(tmp_path, "train")
    assert str(tmp_path / "train.txt") in str(info.value) and "\n" not in str(info.value)
    (tmp_path / "val.txt").write_text("a b\n")
    with pytest.raises(ShapeError, match="val.txt.*line 1"):
        read_split(tmp_path, "val")
    (tmp_path / "test.txt").write_text("missing\n\n")
    assert read_split(tmp_path, "test") == ["missing"]
    with pytest.raises(ShapeError, match="missing.json"):
        load_split(tmp_path, "test")


# ----------------------------------------------------------------------------- CLI

@pytest.fixture
def data_cli(monkeypatch):
    """``jaxstruct.cli.main`` with only the data command (the other modules are not needed)."""
    monkeypatch.setattr(cli, "_COMMAND_MODULES", ("data",))
    return cli.main


def test_cli_synth_writes_the_layout(tmp_path, data_cli, capsys):
    out = tmp_path / "chair_hier"
    assert data_cli(["data", "synth", "--n", "4", "--out", str(out), "--seed", "2", "--n-parts", "16",
                     "--defects", "hovering"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and "4 chairs" in lines[0] and str(out) in lines[0] and "mean" in lines[0]
    assert sorted(read_split(out, "train") + read_split(out, "val") + read_split(out, "test")) == \
        sorted(p.stem for p in out.glob("*.json"))
    assert len(list(out.glob("*.json"))) == 4


@pytest.mark.parametrize("argv", [["--defects", "hovering,bogus"], ["--n", "0"], ["--n-parts", "500"]])
def test_cli_synth_usage_errors_exit_2_with_one_line(tmp_path, data_cli, capsys, argv):
    base = {"--n": "2", "--out": str(tmp_path / "x")}
    base.update(dict(zip(argv[::2], argv[1::2])))
    assert data_cli(["data", "synth"] + [v for kv in base.items() for v in kv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxstruct data: error:")
