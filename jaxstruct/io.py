"""StructureNet hierarchy JSON: load, validate, save (exact round trip of what was read)."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from jaxstruct.shape import EDGE_TYPES, Edge, Node

_NODE_KEYS = ("id", "label", "box", "children", "edges")
_EDGE_KEYS = ("part_a", "part_b", "type", "params", "dist")


class ShapeError(ValueError):
    """A user mistake in a shape file; ``str()`` is one line naming the file and the node."""

    def __init__(self, source: str, node_path: str | None, message: str):
        self.source, self.node_path, self.message = source, node_path, message
        where = f"{source}: node {node_path}" if node_path else source
        super().__init__(f"{where}: {message}")


def load_shape(path: str | os.PathLike) -> Node:
    """Read and validate one hierarchy file; raises ``ShapeError`` on any problem."""
    source = os.fspath(path)
    try:
        with open(source, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise ShapeError(source, None, f"cannot read file ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise ShapeError(source, None, "not a UTF-8 text file") from None
    return loads_shape(text, source)


def loads_shape(text: str, source: str = "<string>") -> Node:
    try:
        data = json.loads(text, parse_constant=lambda c: float(c))
    except json.JSONDecodeError as e:
        raise ShapeError(source, None, f"malformed JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    return shape_from_dict(data, source)


def shape_from_dict(data: Any, source: str = "<dict>") -> Node:
    if not isinstance(data, dict):
        raise ShapeError(source, None, "the top level must be a JSON object (the root node)")
    return _parse_node(data, source, None)


def _parse_node(data: Any, source: str, parent_path: str | None, index: int | None = None) -> Node:
    label = data.get("label") if isinstance(data, dict) else None
    name = label if isinstance(label, str) and label else "?"
    path = name if parent_path is None else f"{parent_path}/{name}[{index}]"
    if not isinstance(data, dict):
        raise ShapeError(source, path, "a node must be a JSON object")

    def fail(msg: str):
        raise ShapeError(source, path, msg)

    for key in ("id", "label", "box"):
        if key not in data:
            fail(f"missing field '{key}'")
    node_id = data["id"]
    if isinstance(node_id, bool) or not isinstance(node_id, int):
        fail(f"'id' must be an integer (got {node_id!r})")
    if not isinstance(label, str) or not label:
        fail("'label' must be a non-empty string")
    box = _parse_box(data["box"], fail)

    children_raw = data.get("children", [])
    if not isinstance(children_raw, list):
        fail("'children' must be a list")
    children = tuple(_parse_node(c, source, path, i) for i, c in enumerate(children_raw))
    if "children" in data and not children and parent_path is None:
        fail("empty shape: the root has no parts")

    edges_raw = data.get("edges", [])
    if not isinstance(edges_raw, list):
        fail("'edges' must be a list")
    edges = tuple(_parse_edge(e, len(children), fail, i) for i, e in enumerate(edges_raw))

    return Node(id=node_id, label=label, box=box, children=children, edges=edges,
                extra=tuple((k, v) for k, v in data.items() if k not in _NODE_KEYS),
                has_children_key="children" in data, has_edges_key="edges" in data)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _parse_box(raw: Any, fail) -> np.ndarray:
    if not isinstance(raw, list) or len(raw) != 12 or not all(_is_number(v) for v in raw):
        fail("'box' must be a list of 12 numbers (center, size, x axis, y axis)")
    box = np.array(raw, dtype=np.float64)
    if not np.all(np.isfinite(box)):
        bad = [i for i, v in enumerate(raw) if not math.isfinite(v)]
        fail(f"'box' has non-finite values at positions {bad}")
    if np.any(box[3:6] <= 0):
        fail(f"box size must be positive (got {box[3:6].tolist()})")
    x, y = box[6:9], box[9:12]
    nx, ny = np.linalg.norm(x), np.linalg.norm(y)
    if nx < 1e-9 or ny < 1e-9:
        fail("box axis vector is zero")
    if np.linalg.norm(np.cross(x / nx, y / ny)) < 1e-6:
        fail("box x and y axes are parallel")
    return box


def _parse_edge(raw: Any, n_children: int, fail, index: int) -> Edge:
    if not isinstance(raw, dict):
        fail(f"edge {index} must be a JSON object")
    for key in ("part_a", "part_b", "type"):
        if key not in raw:
            fail(f"edge {index} is missing field '{key}'")
    a, b, kind = raw["part_a"], raw["part_b"], raw["type"]
    for name, v in (("part_a", a), ("part_b", b)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < n_children:
            fail(f"edge {index}: '{name}' must index one of the {n_children} children (got {v!r})")
    if kind not in EDGE_TYPES:
        fail(f"edge {index}: unknown type {kind!r} (expected one of {', '.join(EDGE_TYPES)})")
    params = raw.get("params", [])
    if not isinstance(params, list) or not all(_is_number(v) for v in params):
        fail(f"edge {index}: 'params' must be a list of numbers")
    if not all(math.isfinite(v) for v in params):
        fail(f"edge {index}: 'params' has non-finite values")
    dist = raw.get("dist")
    if dist is not None and not _is_number(dist):
        fail(f"edge {index}: 'dist' must be a number")
    extra = tuple((k, v) for k, v in raw.items() if k not in _EDGE_KEYS)
    if "params" not in raw:
        extra += (("__no_params__", True),)
    return Edge(part_a=a, part_b=b, type=kind, params=tuple(params), dist=dist, extra=extra)


def shape_to_dict(node: Node) -> dict:
    """The JSON object of a node, keys in StructureNet's order, floats unchanged."""
    out: dict[str, Any] = {"id": int(node.id), "label": node.label,
                           "box": [float(v) for v in node.box]}
    if node.children or node.has_children_key:
        out["children"] = [shape_to_dict(c) for c in node.children]
    if node.edges or node.has_edges_key:
        out["edges"] = [_edge_to_dict(e) for e in node.edges]
    out.update(node.extra)
    return out


def _edge_to_dict(edge: Edge) -> dict:
    out: dict[str, Any] = {"part_a": int(edge.part_a), "part_b": int(edge.part_b), "type": edge.type}
    extra = dict(edge.extra)
    if not extra.pop("__no_params__", False):
        out["params"] = [float(v) for v in edge.params]
    if edge.dist is not None:
        out["dist"] = float(edge.dist)
    out.update(extra)
    return out


def dumps_shape(node: Node) -> str:
    return json.dumps(shape_to_dict(node))


def save_shape(node: Node, path: str | os.PathLike) -> None:
    """Write atomically (a partial file never replaces a good one)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(dumps_shape(node))
    os.replace(tmp, path)
