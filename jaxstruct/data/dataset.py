"""StructureNet-style data directories (``chair_hier/``): split lists and the shapes they name.

A data directory holds ``<id>.json`` per shape and split lists such as ``train.txt`` or
``train_no_other_less_than_10_parts.txt`` with one shape id a line (blank lines ignored).
"""

from __future__ import annotations

import errno
import os

from jaxstruct.io import ShapeError, load_shape
from jaxstruct.shape import Node


def split_path(data_dir: str | os.PathLike, split_name: str) -> str:
    """The list file of a split: ``split_name`` with or without its ``.txt``."""
    name = split_name if split_name.endswith(".txt") else f"{split_name}.txt"
    return os.path.join(os.fspath(data_dir), name)


def read_split(data_dir: str | os.PathLike, split_name: str) -> list[str]:
    """The shape ids of a split list, in file order.

    Raises ``FileNotFoundError`` (naming the file) when the list is missing and ``ShapeError``
    (one line, naming the file and the line) for an unreadable list or a malformed id.
    """
    path = split_path(data_dir, split_name)
    if not os.path.isfile(path):
        raise FileNotFoundError(errno.ENOENT, "split list not found", path)
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as e:
        raise ShapeError(path, None, f"cannot read split list ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise ShapeError(path, None, "split list is not a UTF-8 text file") from None
    ids = []
    for line_no, line in enumerate(lines, 1):
        shape_id = line.strip()
        if not shape_id:
            continue
        if any(c.isspace() for c in shape_id) or "/" in shape_id or "\\" in shape_id or shape_id in (".", ".."):
            raise ShapeError(path, None, f"line {line_no}: {shape_id!r} is not a shape id")
        ids.append(shape_id)
    return ids


def load_split(data_dir: str | os.PathLike, split_name: str) -> list[Node]:
    """The shapes of a split list, in file order; errors as ``read_split`` and ``load_shape``
    (a missing ``<id>.json`` is a ``ShapeError`` naming it)."""
    return [load_shape(os.path.join(os.fspath(data_dir), f"{shape_id}.json"))
            for shape_id in read_split(data_dir, split_name)]
