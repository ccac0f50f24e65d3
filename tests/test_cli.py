"""The moi and render commands: output fields, gradients, and one-line errors for bad input."""

import json

import pytest

from jaxstruct.cli import main

COMPILE_BOUND = True  # XLA's optimisations off for this module's programs (tests/conftest.py)

CHAIR = "tests/data/partnet_chair_example.json"
GOOD_BOX = [0, 0.5, 0, 1, 1, 1, 1, 0, 0, 0, 1, 0]


def shape_file(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def one_box(box, extra=""):
    return json.dumps({"id": 0, "label": "chair", "box": box}) if not extra else extra


BAD_INPUTS = {
    "malformed.json": ('{"id": 0, "label": "chair", "box": [', "malformed JSON"),
    "missing.json": ('{"id": 0, "label": "chair", "children": []}', "node chair: missing field 'box'"),
    "nonfinite.json": ('{"id": 0, "label": "chair", "box": [0, 0, 0, 1, NaN, 1, 1, 0, 0, 0, 1, 0]}',
                       "non-finite"),
    "size.json": (json.dumps({"id": 0, "label": "chair", "box": GOOD_BOX, "children": [
        {"id": 1, "label": "leg", "box": [0, 0, 0, 1, 0, 1, 1, 0, 0, 0, 1, 0]}]}),
        "node chair/leg[0]: box size must be positive"),
    "zero_axis.json": (json.dumps({"id": 0, "label": "chair", "box": [0, 0, 0, 1, 1, 1, 0, 0, 0, 0, 1, 0]}),
                       "axis vector is zero"),
    "parallel.json": (json.dumps({"id": 0, "label": "chair", "box": [0, 0, 0, 1, 1, 1, 1, 0, 0, 2, 0, 0]}),
                      "parallel"),
    "empty.json": (json.dumps({"id": 0, "label": "chair", "box": GOOD_BOX, "children": []}), "empty shape"),
}


def test_moi_json_fields_on_the_real_chair(capsys):
    assert main(["moi", CHAIR, "--json", "--grad"]) == 0
    (record,) = json.loads(capsys.readouterr().out)
    assert record["path"] == CHAIR
    assert record["moi"] < 1e-6 and record["hover_penalty"] == 0.0
    assert record["status"] == "successful"
    assert record["n_parts"] == 6 and record["n_interfaces"] == 9
    assert record["grounded"] == [True] * 6
    assert len(record["grad"]) == 6 and all(len(row) == 12 for row in record["grad"])
    assert record["residual"] < 1e-9


def test_moi_scores_any_labels(tmp_path, capsys):
    path = shape_file(tmp_path, "thing.json", one_box(GOOD_BOX).replace('"chair"', '"not_a_chair_label"'))
    assert main(["moi", path, "--json"]) == 0
    (record,) = json.loads(capsys.readouterr().out)
    assert record["n_parts"] == 1 and record["moi"] < 1e-12


@pytest.mark.parametrize("name", sorted(BAD_INPUTS))
def test_bad_input_is_one_line_exit_2_and_other_files_still_scored(tmp_path, capsys, name):
    text, expected = BAD_INPUTS[name]
    bad = shape_file(tmp_path, name, text)
    assert main(["moi", bad, CHAIR, "--json"]) == 2
    captured = capsys.readouterr()
    err_lines = captured.err.strip().splitlines()
    assert len(err_lines) == 1, captured.err
    assert bad in err_lines[0] and expected in err_lines[0]
    assert "Traceback" not in captured.err
    (record,) = json.loads(captured.out)
    assert record["path"] == CHAIR


def test_unreadable_file(capsys):
    assert main(["moi", "/nonexistent/shape.json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/nonexistent/shape.json" in err[0]


def test_render_png_and_mesh(tmp_path, capsys):
    png, glb = tmp_path / "chair.png", tmp_path / "chair.glb"
    assert main(["render", CHAIR, "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["render", CHAIR, "--out", str(glb)]) == 0
    import trimesh
    scene = trimesh.load(str(glb))
    assert len(scene.geometry) >= 6
    assert main(["render", CHAIR, "--out", str(tmp_path / "chair.bmp")]) == 2
    assert "unknown output type" in capsys.readouterr().err
