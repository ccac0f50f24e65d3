"""``jaxstruct moi --export DIR``: the exported force systems, read back with nothing but json, numpy
and scipy, give the MOI that ``moi`` reports; the export changes nothing else ``moi`` prints."""

import contextlib
import io
import json

import numpy as np
import pytest
import scipy.optimize

from jaxstruct.cli import main
from jaxstruct.io import load_shape, save_shape
from jaxstruct.shape import leaf_boxes, make_leaf, make_node, replace_leaf_boxes
from shapes import block_on_ground, floating_block, overhang

COMPILE_BOUND = True  # XLA's optimisations off for this module's programs (tests/conftest.py)

CHAIR = "tests/data/partnet_chair_example.json"

# The reported (polished) MOI against the exact optimum of the exported QP, relative: the
# README's 1e-6 (the relaxed optimum alone was 1.2e-5 and 3.5e-5 low on the two infeasible
# shapes below, so this fails without the polish)
MOI_RTOL = 1e-6
# MOI of a feasible shape, relative to the squared total weight: README's "below 1e-12"
MOI_ATOL_PER_WEIGHT2 = 1e-12
# how tightly the independent solve below must bracket the optimum (relative gap)
CERTIFICATE_GAP = 1e-6


# --- an independent solver of the exported QP (json arrays only, no jaxstruct) ---------------

def equilibrium_equations(data: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(A (6 Pa, 4 V), b (6 Pa,))`` with ``A x = b`` the force and torque balance of the Pa
    active parts, x per vertex ``(c, s, f1, f2)``: force on part_b ``c n - s n + f1 t1 + f2 t2``,
    its opposite on part_a, torques about each part's centroid; b holds the weights (+y)."""
    vertices = np.asarray(data["vertices"], float).reshape(-1, 3)
    normals = np.asarray(data["normals"], float).reshape(-1, 3)
    tangents = np.asarray(data["tangents"], float).reshape(-1, 2, 3)
    centroids = np.asarray(data["centroids"], float).reshape(-1, 3)
    weights = np.asarray(data["weights"], float)
    active = np.flatnonzero(data["active"])
    row_of = {int(p): k for k, p in enumerate(active)}
    a = np.zeros((6 * len(active), 4 * len(vertices)))
    b = np.zeros(6 * len(active))
    b[6 * np.arange(len(active)) + 1] = weights[active]
    for i, vertex in enumerate(vertices):
        directions = (normals[i], -normals[i], tangents[i, 0], tangents[i, 1])
        for part, sign in ((data["part_b"][i], 1.0), (data["part_a"][i], -1.0)):
            if part == -1:
                continue
            k = row_of[part]
            for j, direction in enumerate(directions):
                a[6 * k:6 * k + 3, 4 * i + j] += sign * direction
                a[6 * k + 3:6 * k + 6, 4 * i + j] += np.cross(vertex - centroids[part], sign * direction)
    return a, b


def pyramid_rows(n_vertices: int, alpha: float) -> np.ndarray:
    """``F (4 V, 4 V)``, ``F x >= 0``: ``alpha c ∓ f1 >= 0`` and ``alpha c ∓ f2 >= 0`` per vertex."""
    per_vertex = np.array([[alpha, 0, -1, 0], [alpha, 0, 1, 0], [alpha, 0, 0, -1], [alpha, 0, 0, 1]], float)
    return np.kron(np.eye(n_vertices), per_vertex)


LP_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


def certified_moi(data: dict) -> tuple[float, float]:
    """``(lower, upper)`` bounds on ``min sum s^2`` over the exported constraints.

    An LP (min sum s) settles MOI = 0. Otherwise the Lagrange dual
    ``max_y b.y - sum_i relu(a_si.y)^2 / 4`` s.t. ``(A r).y <= 0`` for the four pyramid rays r of
    every vertex (SLSQP, 6 Pa unknowns) gives the lower bound, and a primal point (an LP for
    the tensions nearest, in L1, to the dual's ``s_i = relu(a_si.y) / 2``) the upper bound.
    """
    a, b = equilibrium_equations(data)
    n_x = a.shape[1]
    n_vertices = n_x // 4
    scale = np.abs(b).max()
    b = b / scale
    pyramid = pyramid_rows(n_vertices, data["alpha"])
    bounds = [(0, None), (0, None), (None, None), (None, None)] * n_vertices
    tension = np.zeros((n_vertices, n_x))
    tension[np.arange(n_vertices), 4 * np.arange(n_vertices) + 1] = 1.0
    least_tension = scipy.optimize.linprog(tension.sum(0), A_ub=-pyramid, b_ub=np.zeros(n_x), A_eq=a, b_eq=b,
                                           bounds=bounds, method="highs", options=LP_OPTIONS)
    assert least_tension.status == 0, least_tension.message  # some equilibrium exists
    if least_tension.fun <= 1e-12:
        return 0.0, float(least_tension.fun * scale) ** 2

    a_s = a[:, 1::4]
    rays = np.concatenate([a[:, 0::4] + data["alpha"] * (s1 * a[:, 2::4] + s2 * a[:, 3::4])
                           for s1 in (1, -1) for s2 in (1, -1)], axis=1)
    dual = scipy.optimize.minimize(
        lambda y: -(b @ y) + np.sum(np.maximum(a_s.T @ y, 0.0) ** 2) / 4,
        np.zeros(len(b)), jac=lambda y: -b + a_s @ np.maximum(a_s.T @ y, 0.0) / 2, method="SLSQP",
        constraints=[{"type": "ineq", "fun": lambda y: -rays.T @ y, "jac": lambda y: -rays.T}],
        options={"ftol": 1e-16, "maxiter": 1000})
    # dual feasible (to rounding), so -dual.fun is a lower bound
    assert np.all(rays.T @ dual.x <= 1e-12 * max(1.0, np.abs(dual.x).max()))
    s_dual = np.maximum(a_s.T @ dual.x, 0.0) / 2
    eye = np.eye(n_vertices)
    nearest = scipy.optimize.linprog(
        np.concatenate([np.zeros(n_x), np.ones(n_vertices)]),
        A_ub=np.block([[-pyramid, np.zeros((n_x, n_vertices))], [tension, -eye], [-tension, -eye]]),
        b_ub=np.concatenate([np.zeros(n_x), s_dual, -s_dual]),
        A_eq=np.hstack([a, np.zeros((len(b), n_vertices))]), b_eq=b,
        bounds=bounds + [(0, None)] * n_vertices, method="highs", options=LP_OPTIONS)
    assert nearest.status == 0, nearest.message
    x = nearest.x[:n_x]
    assert np.abs(a @ x - b).max() < 1e-9 and np.all(pyramid @ x >= -1e-9 * np.abs(x).max())
    return float(-dual.fun * scale**2), float(np.sum(x[1::4] ** 2) * scale**2)


def test_certified_moi_of_a_hand_solved_system():
    """A unit weight on two ground vertices at x = -1 and x = 1 with its centroid at x = 2: the
    net normal forces y1, y2 (y = c - s) meet y1 + y2 = 1 and, about the centroid, 3 y1 + y2 = 0,
    so y1 = -1/2: the vertex at x = -1 needs tension 1/2 (and no friction: c = 0 there), MOI 1/4."""
    data = {"vertices": [[-1, 0, 0], [1, 0, 0]], "normals": [[0, 1, 0]] * 2,
            "tangents": [[[1, 0, 0], [0, 0, 1]]] * 2, "part_a": [-1, -1], "part_b": [0, 0],
            "centroids": [[2, 0, 0]], "weights": [1.0], "active": [True], "alpha": 0.7}
    lower, upper = certified_moi(data)
    assert lower == pytest.approx(0.25, rel=1e-9) and upper == pytest.approx(0.25, rel=1e-9)


# --- the exported files ------------------------------------------------------------------------

def write_leaves(tmp_path, name, boxes):
    """A shape file whose leaves are ``boxes`` (P, 12)."""
    path = tmp_path / f"{name}.json"
    save_shape(make_node("chair", [make_leaf("part", box, id=i + 1) for i, box in enumerate(boxes)]), path)
    return str(path)


def short_leg_chair(tmp_path):
    """The real chair with its first leg lifted 0.05 off the ground: it hangs from the seat."""
    chair = load_shape(CHAIR)
    boxes = leaf_boxes(chair)
    boxes[2, 1] += 0.05
    path = tmp_path / "short_leg_chair.json"
    save_shape(replace_leaf_boxes(chair, boxes), path)
    return str(path)


@pytest.fixture(scope="module")
def shape_paths(tmp_path_factory):
    """``{name: shape file}``: a block on the ground, a block hovering over another, an overhang
    (infeasible), the real chair and the real chair with a short leg (infeasible)."""
    tmp_path = tmp_path_factory.mktemp("shapes")
    return {"block": write_leaves(tmp_path, "block", block_on_ground()),
            "floating": write_leaves(tmp_path, "floating", floating_block()),
            "overhang": write_leaves(tmp_path, "overhang", overhang(0.7)),
            "chair": CHAIR, "short_leg_chair": short_leg_chair(tmp_path)}


def run_moi(capsys, args):
    code = main(["moi", *args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def records(shape_paths, tmp_path_factory):
    """``{name: (shape path, leaf boxes, its moi --json record, its exported record)}``."""
    out = tmp_path_factory.mktemp("forces")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(["moi", *shape_paths.values(), "--json", "--export", str(out)]) == 0
    printed = {r["path"]: r for r in json.loads(stdout.getvalue())}
    result = {}
    for name, path in shape_paths.items():
        stem = path.rsplit("/", 1)[-1].removesuffix(".json")
        with open(out / f"{stem}.forces.json") as f:
            result[name] = (path, leaf_boxes(load_shape(path)), printed[path], json.load(f))
    return result


@pytest.mark.parametrize("name", ["block", "floating", "overhang", "chair", "short_leg_chair"])
def test_exported_system_solved_independently_gives_the_reported_moi(records, name):
    path, boxes, printed, data = records[name]
    assert data["moi"] == printed["moi"] and data["hover_penalty"] == printed["hover_penalty"]
    lower, upper = certified_moi(data)
    assert upper - lower <= CERTIFICATE_GAP * upper + 1e-300
    weight = np.sum(np.asarray(data["weights"])[np.asarray(data["active"])])
    atol = MOI_ATOL_PER_WEIGHT2 * weight**2
    assert lower * (1 - MOI_RTOL) - atol <= data["moi"] <= upper * (1 + MOI_RTOL) + atol
    if name in ("block", "floating", "overhang", "short_leg_chair"):  # analytic: stands or needs tension
        assert (lower > 1e3 * atol) == (name in ("overhang", "short_leg_chair"))


@pytest.mark.parametrize("name", ["block", "floating", "overhang", "chair", "short_leg_chair"])
def test_exported_arrays_follow_the_stated_layout(records, name):
    path, boxes, printed, data = records[name]
    n_vertices, n_parts = len(data["vertices"]), len(boxes)
    assert np.shape(data["vertices"]) == np.shape(data["normals"]) == (n_vertices, 3)
    assert np.shape(data["tangents"]) == (n_vertices, 2, 3)
    assert np.shape(data["centroids"]) == (n_parts, 3) and len(data["weights"]) == len(data["active"]) == n_parts
    np.testing.assert_allclose(data["centroids"], boxes[:, 0:3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(data["weights"], np.prod(boxes[:, 3:6], axis=1), rtol=1e-15)
    assert data["active"] == printed["grounded"] and data["alpha"] == 0.7
    assert data["status"] == printed["status"] == "successful" and data["path"] == path
    frames = np.concatenate([np.asarray(data["tangents"]), np.asarray(data["normals"])[:, None]], axis=1)
    np.testing.assert_allclose(frames @ frames.transpose(0, 2, 1), np.broadcast_to(np.eye(3), frames.shape),
                               atol=1e-12)  # (t1, t2, n) orthonormal at every vertex
    active_or_ground = {-1} | {p for p in range(n_parts) if data["active"][p]}
    assert set(data["part_a"]) | set(data["part_b"]) <= active_or_ground
    assert all(a != b for a, b in zip(data["part_a"], data["part_b"]))
    assert "part_b" in data["convention"] and "-1 is the ground" in data["convention"]


def test_a_block_on_the_ground_pushes_up_along_the_normal(records):
    """The convention's sign: the ground (part_a = -1) pushes the block (part_b) along +n, so
    n is +y and the compressions alone carry the weight (MOI 0 above)."""
    _, _, _, data = records["block"]
    assert set(data["part_a"]) == {-1} and set(data["part_b"]) == {0}
    np.testing.assert_allclose(data["normals"], [[0, 1, 0]] * len(data["normals"]), atol=1e-15)


def test_a_hovering_part_has_no_equations_but_keeps_its_weight(records):
    _, _, printed, data = records["floating"]
    assert data["active"] == [True, False] and data["weights"] == [1.0, 0.125]
    assert data["hover_penalty"] == pytest.approx(2.0, rel=1e-12) and printed["hover_penalty"] == data["hover_penalty"]


def test_export_changes_nothing_moi_prints(shape_paths, tmp_path, capsys):
    out = tmp_path / "forces"
    for output_format in ([], ["--json"]):
        plain = run_moi(capsys, [*shape_paths.values(), *output_format])
        with_export = run_moi(capsys, [*shape_paths.values(), *output_format, "--export", str(out)])
        assert plain == with_export and plain[0] == 0 and plain[2] == ""
    assert len(list(out.iterdir())) == len(shape_paths)


def test_bad_file_is_one_line_exit_2_and_the_others_are_exported(tmp_path, capsys):
    bad = tmp_path / "broken.json"
    bad.write_text('{"id": 0, "label": "chair", "box": [')
    good = write_leaves(tmp_path, "good", block_on_ground())
    out = tmp_path / "forces"
    code, stdout, stderr = run_moi(capsys, [str(bad), good, "--export", str(out)])
    assert code == 2
    (line,) = stderr.strip().splitlines()
    assert str(bad) in line and "malformed JSON" in line
    assert sorted(p.name for p in out.iterdir()) == ["good.forces.json"]
    assert good in stdout and str(bad) not in stdout


def test_two_files_with_one_stem_export_the_first_and_name_the_second(tmp_path, capsys):
    first = write_leaves(tmp_path, "block", block_on_ground())
    (tmp_path / "other").mkdir()
    second = write_leaves(tmp_path / "other", "block", overhang(0.7))
    out = tmp_path / "forces"
    code, _, stderr = run_moi(capsys, [first, second, "--export", str(out)])
    assert code == 2
    (line,) = stderr.strip().splitlines()
    assert second in line and "overwrite" in line
    with open(out / "block.forces.json") as f:
        assert json.load(f)["path"] == first


def test_an_export_directory_that_cannot_be_made_is_one_line_exit_2(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    good = write_leaves(tmp_path, "good", block_on_ground())
    code, stdout, stderr = run_moi(capsys, [good, "--export", str(blocker / "forces")])
    assert code == 2 and good in stdout
    (line,) = stderr.strip().splitlines()
    assert str(blocker / "forces") in line
