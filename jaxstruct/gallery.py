"""A static sample gallery: ``write_gallery([dir, ...], out)`` → ``out/index.html``.

Every StructureNet JSON of each directory is scored (MOI, Hover Penalty, batched) and rendered;
the page shows one column per directory (a baseline and a physics model side by side), a card
per shape with its render, MOI, HP, its kind (feasible / hovering / infeasible) and links to its
JSON and GLB. Sorting and filtering run in the page (no network); the URL hash holds the view
(``#sort=moi&order=desc&show=hovering,infeasible``), so a view can be shared or scripted.
"""

from __future__ import annotations

import html
import os
import shutil
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from jaxstruct.io import ShapeError, load_shape
from jaxstruct.shape import Node, leaf_boxes, leaf_labels

KINDS = ("feasible", "hovering", "infeasible")
FEASIBLE_RELATIVE_MOI = 1e-6  # MOI / (total weight)² at or below this stands
IMAGE_SIZE = (360, 360)


class Card(NamedTuple):
    """One shape of the gallery; paths are relative to the page."""

    name: str
    column: int
    moi: float
    hover_penalty: float
    kind: str
    image: str
    shape: str
    mesh: str


class GalleryResult(NamedTuple):
    page: Path
    cards: list[Card]
    errors: list[str]          # one line per file that could not be read


def shape_kind(moi: float, hover_penalty: float, grounded: np.ndarray, boxes: np.ndarray) -> str:
    """``hovering`` when a part has no path to the ground, else ``feasible`` when the MOI is
    negligible next to the squared total weight (box volume, density 1), else ``infeasible``."""
    if not np.all(grounded) or hover_penalty > 0:
        return "hovering"
    weight = float(np.prod(np.abs(boxes[:, 3:6]), axis=1).sum())
    return "feasible" if moi <= FEASIBLE_RELATIVE_MOI * weight ** 2 else "infeasible"


def _read_shapes(directory: str) -> tuple[list[tuple[str, Node]], list[str]]:
    shapes, errors = [], []
    for path in sorted(Path(directory).glob("*.json")):
        try:
            shapes.append((path.stem, load_shape(path)))
        except ShapeError as e:
            errors.append(str(e))
    return shapes, errors


def write_gallery(directories: Sequence[str], out: str, titles: Sequence[str] | None = None) -> GalleryResult:
    """Score and render every ``*.json`` of each directory into ``out`` (images/, shapes/,
    meshes/ and index.html). A file that cannot be read is reported in ``errors`` and left out;
    a directory with no shapes raises ``ValueError``."""
    from jaxstruct import api
    from jaxstruct.render import export_mesh, render_png

    titles = list(titles) if titles else [os.path.basename(os.path.normpath(d)) or d for d in directories]
    out_dir = Path(out)
    columns, errors = [], []
    for directory in directories:
        if not os.path.isdir(directory):
            raise ValueError(f"{directory}: not a directory")
        shapes, bad = _read_shapes(directory)
        errors += bad
        if not shapes and not bad:
            raise ValueError(f"{directory}: no *.json shapes")
        columns.append(shapes)
    flat = [(c, name, shape) for c, shapes in enumerate(columns) for name, shape in shapes]
    scores = api.physics([shape for _, _, shape in flat]) if flat else []
    cards = []
    for (column, name, shape), score in zip(flat, scores):
        stem = f"{column}/{name}"
        for sub in ("images", "shapes", "meshes"):
            (out_dir / sub / str(column)).mkdir(parents=True, exist_ok=True)
        boxes, labels = leaf_boxes(shape), leaf_labels(shape)
        render_png(out_dir / "images" / f"{stem}.png", boxes, labels, interfaces=score.interfaces.polygons(),
                   grounded=score.grounded, size=IMAGE_SIZE, legend=False)
        export_mesh(out_dir / "meshes" / f"{stem}.glb", boxes, labels, interfaces=score.interfaces.polygons())
        shutil.copyfile(os.path.join(directories[column], f"{name}.json"), out_dir / "shapes" / f"{stem}.json")
        cards.append(Card(name, column, score.moi, score.hover_penalty,
                          shape_kind(score.moi, score.hover_penalty, score.grounded, boxes),
                          f"images/{stem}.png", f"shapes/{stem}.json", f"meshes/{stem}.glb"))
    page = out_dir / "index.html"
    out_dir.mkdir(parents=True, exist_ok=True)
    page.write_text(gallery_html(cards, titles), encoding="utf-8")
    return GalleryResult(page, cards, errors)


def _number(value: float) -> str:
    return f"{value:.3g}" if np.isfinite(value) else "nan"


def _card_html(card: Card) -> str:
    name = html.escape(card.name)
    return (f'<div class="card {card.kind}" data-name="{name}" data-moi="{card.moi!r}" '
            f'data-hp="{card.hover_penalty!r}" data-kind="{card.kind}">'
            f'<img src="{html.escape(card.image)}" alt="{name}" width="{IMAGE_SIZE[0] // 2}" '
            f'height="{IMAGE_SIZE[1] // 2}">'
            f'<div class="name">{name}</div>'
            f'<div class="scores">MOI {_number(card.moi)} · HP {_number(card.hover_penalty)}'
            f' <span class="kind">{card.kind}</span></div>'
            f'<div class="links"><a href="{html.escape(card.shape)}">json</a> '
            f'<a href="{html.escape(card.mesh)}">glb</a></div></div>')


def _column_html(index: int, title: str, cards: list[Card]) -> str:
    counts = {kind: sum(c.kind == kind for c in cards) for kind in KINDS}
    summary = ", ".join(f"{counts[k]} {k}" for k in KINDS)
    body = "\n".join(_card_html(c) for c in cards)
    return (f'<section class="column" data-column="{index}"><h2>{html.escape(title)}</h2>'
            f'<p class="summary">{len(cards)} shapes: {summary}</p>'
            f'<div class="cards">\n{body}\n</div></section>')


def gallery_html(cards: Sequence[Card], titles: Sequence[str]) -> str:
    """The page: columns of cards, controls for sort (name / MOI / HP), order and kinds shown."""
    columns = "\n".join(_column_html(i, t, [c for c in cards if c.column == i]) for i, t in enumerate(titles))
    kinds = " ".join(f'<label><input type="checkbox" class="show" value="{k}" checked> {k}</label>' for k in KINDS)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>jaxstruct gallery</title>
<style>
body {{ font-family: sans-serif; margin: 1em; background: #fafafa; }}
.controls {{ margin-bottom: 1em; }} .controls > * {{ margin-right: 1.2em; }}
.columns {{ display: flex; gap: 1.5em; align-items: flex-start; }}
.column {{ flex: 1; }} .cards {{ display: flex; flex-wrap: wrap; gap: 0.6em; }}
.card {{ background: white; border: 2px solid #ccc; border-radius: 6px; padding: 4px; width: 186px; font-size: 12px; }}
.card.feasible {{ border-color: #4a4; }} .card.hovering {{ border-color: #d33; }} .card.infeasible {{ border-color: #e90; }}
.card.hidden {{ display: none; }} .name {{ font-weight: bold; overflow: hidden; text-overflow: ellipsis; }}
.kind {{ font-style: italic; }}
</style></head>
<body data-images-loaded="0" data-images-failed="0">
<h1>jaxstruct gallery</h1>
<div class="controls">
<label>sort by <select id="sort"><option value="name">name</option><option value="moi">MOI</option>
<option value="hp">hover penalty</option></select></label>
<label>order <select id="order"><option value="asc">ascending</option><option value="desc">descending</option></select></label>
<span>show {kinds}</span>
</div>
<div class="columns">
{columns}
</div>
<script>
function readHash() {{
  const params = new URLSearchParams(location.hash.slice(1));
  if (params.has("sort")) document.getElementById("sort").value = params.get("sort");
  if (params.has("order")) document.getElementById("order").value = params.get("order");
  if (params.has("show")) {{
    const shown = params.get("show").split(",");
    document.querySelectorAll("input.show").forEach(box => {{ box.checked = shown.includes(box.value); }});
  }}
}}
function writeHash() {{
  const shown = [...document.querySelectorAll("input.show")].filter(b => b.checked).map(b => b.value);
  history.replaceState(null, "", "#sort=" + document.getElementById("sort").value + "&order=" +
                       document.getElementById("order").value + "&show=" + shown.join(","));
}}
function key(card, by) {{
  return by === "name" ? card.dataset.name : Number(by === "moi" ? card.dataset.moi : card.dataset.hp);
}}
function apply() {{
  const by = document.getElementById("sort").value, sign = document.getElementById("order").value === "desc" ? -1 : 1;
  const shown = new Set([...document.querySelectorAll("input.show")].filter(b => b.checked).map(b => b.value));
  document.querySelectorAll(".cards").forEach(list => {{
    const cards = [...list.children];
    cards.sort((a, b) => {{
      const ka = key(a, by), kb = key(b, by);
      if (ka < kb || (Number.isNaN(kb) && !Number.isNaN(ka))) return -sign;
      if (ka > kb || (Number.isNaN(ka) && !Number.isNaN(kb))) return sign;
      return a.dataset.name < b.dataset.name ? -1 : a.dataset.name > b.dataset.name ? 1 : 0;
    }});
    cards.forEach(card => {{ card.classList.toggle("hidden", !shown.has(card.dataset.kind)); list.appendChild(card); }});
  }});
}}
function countImages() {{
  const images = [...document.images];
  document.body.dataset.imagesLoaded = images.filter(i => i.complete && i.naturalWidth > 0).length;
  document.body.dataset.imagesFailed = images.filter(i => i.complete && i.naturalWidth === 0).length;
}}
document.querySelectorAll("select, input.show").forEach(el => el.addEventListener("change", () => {{ writeHash(); apply(); }}));
window.addEventListener("hashchange", () => {{ readHash(); apply(); }});
window.addEventListener("load", countImages);
readHash();
apply();
</script>
</body></html>
"""
