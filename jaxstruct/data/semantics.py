"""Part semantics: StructureNet's per-category table (``stats/part_semantics/Chair.txt``).

Each line is ``id full/path kind`` with kind ``leaf``, ``subcomponents`` or ``subtypes``.
StructureNet identifies a node's semantics by its full path from the root
(``chair/chair_base/regular_leg_base/leg``); id 0 is unused (its one-hot width is
``max id + 1``), and the root is id 1.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple, Sequence

_PACKAGED_CHAIR = Path(__file__).resolve().parent / "chair_part_semantics.txt"


class Semantics(NamedTuple):
    """A semantics table; every per-id tuple has length ``n_semantics`` (index = id)."""

    names: tuple[str, ...]  # full paths; names[0] == "" (unused id)
    kinds: tuple[str, ...]  # "leaf" / "subcomponents" / "subtypes"; "" for id 0
    by_path: dict[str, int]  # full path -> id
    by_label: dict[str, tuple[int, ...]]  # last path component (a Node label) -> ids
    children: tuple[tuple[int, ...], ...]  # ids whose path is one component longer
    root_id: int

    @property
    def n_semantics(self) -> int:
        return len(self.names)

    def label(self, sem_id: int) -> str:
        """The Node label (last path component) of an id."""
        return self.names[sem_id].rsplit("/", 1)[-1]

    def is_leaf_kind(self, sem_id: int) -> bool:
        """True where the table allows no children (StructureNet forces such nodes to be leaves)."""
        return not self.children[sem_id]


def load_semantics(path: str | os.PathLike | None = None) -> Semantics:
    """Read a StructureNet part-semantics file (default: the packaged chair table)."""
    source = Path(path) if path is not None else _PACKAGED_CHAIR
    rows: list[tuple[int, str, str]] = []
    with open(source, encoding="utf-8") as f:
        for line_no, line in enumerate(f, 1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != 3 or not fields[0].isdigit():
                raise ValueError(f"{source}:{line_no}: expected 'id path kind', got {line.rstrip()!r}")
            rows.append((int(fields[0]), fields[1], fields[2]))
    if not rows:
        raise ValueError(f"{source}: no semantics")
    n = max(r[0] for r in rows) + 1
    names, kinds = [""] * n, [""] * n
    for sem_id, name, kind in rows:
        if names[sem_id]:
            raise ValueError(f"{source}: id {sem_id} appears twice")
        names[sem_id], kinds[sem_id] = name, kind
    by_path = {name: i for i, name in enumerate(names) if name}
    children: list[list[int]] = [[] for _ in range(n)]
    by_label: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        if not name:
            continue
        by_label.setdefault(name.rsplit("/", 1)[-1], []).append(i)
        if "/" in name:
            parent = name.rsplit("/", 1)[0]
            if parent not in by_path:
                raise ValueError(f"{source}: {name!r} has no parent entry {parent!r}")
            children[by_path[parent]].append(i)
    roots = [i for i, name in enumerate(names) if name and "/" not in name]
    if len(roots) != 1:
        raise ValueError(f"{source}: expected one root path, found {[names[i] for i in roots]}")
    return Semantics(names=tuple(names), kinds=tuple(kinds), by_path=by_path,
                     by_label={k: tuple(v) for k, v in by_label.items()},
                     children=tuple(tuple(c) for c in children), root_id=roots[0])


def _common_suffix_len(a: Sequence[str], b: Sequence[str]) -> int:
    count = 0
    for x, y in zip(reversed(a), reversed(b)):
        if x != y:
            break
        count += 1
    return count


def label_id(sem: Semantics, parent_path_labels: Sequence[str], label: str) -> int:
    """The semantics id of a node labelled ``label`` under the parents ``parent_path_labels``.

    ``parent_path_labels`` are the labels from the root down to the node's parent
    (empty for the root). The exact full path wins; otherwise (an ancestor whose label is
    not in the table's chain, e.g. an extra grouping level) the entry with this label whose
    path shares the longest suffix with the given parents, ties to the lowest id.
    Raises ``ValueError`` for a label the table does not know.
    """
    parents = list(parent_path_labels)
    exact = sem.by_path.get("/".join(parents + [label]))
    if exact is not None:
        return exact
    candidates = sem.by_label.get(label)
    if not candidates:
        where = "/".join(parents + [label])
        raise ValueError(f"{where}: label {label!r} is not in the part semantics table")
    return max(candidates, key=lambda i: (_common_suffix_len(sem.names[i].split("/")[:-1], parents), -i))
