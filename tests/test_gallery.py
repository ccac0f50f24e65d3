"""The sample gallery (``jaxstruct gallery``): scores, files, and the page in headless Chromium."""
import os
import shutil
import subprocess
from html.parser import HTMLParser

import pytest
from shapes import block_on_ground, floating_block, overhang

from jaxstruct.cli import main
from jaxstruct.io import save_shape
from jaxstruct.physics.pipeline import score_shapes
from jaxstruct.shape import make_leaf, make_node

COMPILE_BOUND = True  # XLA's optimisations off for this module's programs (tests/conftest.py)

BASELINE = {"standing": block_on_ground(), "hovering": floating_block(), "tipping": overhang(0.9)}
PHYSICS = {"standing": block_on_ground((1.0, 2.0, 1.0)), "leaning": overhang(0.7)}


def _write_dir(directory, shapes: dict) -> None:
    directory.mkdir()
    for name, boxes in shapes.items():
        save_shape(make_node("chair", [make_leaf("leg", b, id=i + 1) for i, b in enumerate(boxes)]),
                   directory / f"{name}.json")


class _Cards(HTMLParser):
    """The cards of a page, per column, in document order: (name, moi, kind, hidden)."""

    def __init__(self):
        super().__init__()
        self.columns: list[list[tuple]] = []
        self.body: dict = {}
        self.links: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "section" and "data-column" in a:
            self.columns.append([])
        elif tag == "body":
            self.body = a
        elif tag == "div" and "data-kind" in a:
            self.columns[-1].append((a["data-name"], float(a["data-moi"]), a["data-kind"],
                                     "hidden" in a.get("class", "").split()))
        elif tag in ("a", "img"):
            self.links.append(a.get("href") or a.get("src"))


def _parse(text: str) -> _Cards:
    parser = _Cards()
    parser.feed(text)
    return parser


@pytest.fixture(scope="module")
def gallery(tmp_path_factory):
    root = tmp_path_factory.mktemp("gallery")
    _write_dir(root / "baseline", BASELINE)
    _write_dir(root / "physics", PHYSICS)
    (root / "baseline" / "broken.json").write_text('{"id": 0, "label": "chair", "box": [1, 2]}')
    return root


def test_gallery_scores_kinds_files_and_the_bad_file(gallery, capsys):
    out = gallery / "out"
    status = main(["gallery", str(gallery / "baseline"), str(gallery / "physics"), "--out", str(out),
                   "--titles", "baseline,physics"])
    captured = capsys.readouterr()
    assert status == 2  # the broken file: one line naming it, the rest still in the page
    errors = captured.err.strip().splitlines()
    assert len(errors) == 1 and "broken.json" in errors[0] and errors[0].startswith("jaxstruct gallery: error:")
    assert "baseline: 3 shapes (1 feasible, 1 hovering, 1 infeasible)" in captured.out
    assert "physics: 2 shapes (1 feasible, 0 hovering, 1 infeasible)" in captured.out
    page = _parse((out / "index.html").read_text())
    expected = score_shapes([BASELINE[n] for n in sorted(BASELINE)])
    assert [(name, kind) for name, _, kind, _ in page.columns[0]] == [
        ("hovering", "hovering"), ("standing", "feasible"), ("tipping", "infeasible")]
    assert [moi for _, moi, _, _ in page.columns[0]] == [s.moi for s in expected]  # exact, as repr'd
    assert [name for name, *_ in page.columns[1]] == ["leaning", "standing"]
    for link in page.links:
        assert (out / link).is_file() and (out / link).stat().st_size > 0, link
    assert len(page.links) == 3 * 5  # per card: image, json, glb
    assert (out / "meshes/0/standing.glb").read_bytes()[:4] == b"glTF"


def test_gallery_refuses_a_missing_directory(tmp_path, capsys):
    assert main(["gallery", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere: not a directory" in err[0]


def _install_chromium() -> str | None:
    """Debian's chromium, installed when missing (root and apt-get only); None when it cannot be."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found or not shutil.which("apt-get") or os.geteuid() != 0:
        return found
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        subprocess.run(["apt-get", "update", "-qq"], env=env, capture_output=True, timeout=300)
        subprocess.run(["apt-get", "install", "-y", "-qq", "chromium"], env=env, capture_output=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return shutil.which("chromium")


@pytest.fixture(scope="module")
def chromium():
    binary = _install_chromium()
    if binary is None:
        pytest.skip("headless Chromium is not installed and could not be installed (needs root and apt-get)")
    return binary


def _dump_dom(chromium: str, url: str) -> str:
    done = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files",
                           "--virtual-time-budget=10000", "--dump-dom", url],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


@pytest.mark.slow
def test_the_page_renders_loads_its_images_and_sorts_in_chromium(gallery, chromium, tmp_path):
    out = tmp_path / "page"
    assert main(["gallery", str(gallery / "baseline"), str(gallery / "physics"), "--out", str(out)]) == 2
    url = (out / "index.html").as_uri()
    page = _parse(_dump_dom(chromium, url + "#sort=moi&order=desc"))
    assert page.body["data-images-loaded"] == "5" and page.body["data-images-failed"] == "0"
    by_moi = [moi for _, moi, _, _ in page.columns[0]]
    assert by_moi == sorted(by_moi, reverse=True) and by_moi != sorted(by_moi)  # the script reordered
    assert [name for name, *_ in page.columns[0]][0] == "tipping"
    filtered = _parse(_dump_dom(chromium, url + "#sort=name&show=hovering"))
    assert [(name, hidden) for name, _, _, hidden in filtered.columns[0]] == [
        ("hovering", False), ("standing", True), ("tipping", True)]
    assert all(hidden for *_, hidden in filtered.columns[1])
