"""Part trees as padded arrays, so one jitted step serves a whole bucket of shapes.

Layout of one shape (all arrays get a leading batch axis ``B``):

* nodes, breadth-first (root = node 0), padded to ``N = spec.max_nodes``;
* child graphs: every inner node owns one graph of its children, stored by depth level in
  an ``(L, W)`` table (``L = max_depth - 1`` levels that can hold inner nodes, ``W =
  level_width`` graphs a level; level 0 holds only the root at ``w = 0``). A graph's flat
  index is ``level * W + w``. The model runs one vectorised step per level;
* the edge list of each graph, concatenated in file order and padded to ``E = max_edges``,
  with the positions of its symmetry edges and of its adjacency edges in that list (padded
  to ``max_sym_edges`` and ``max_adj_edges``) for the losses that treat them apart;
* subtree terms: StructureNet's structure-consistency losses between the subtrees of two
  related siblings. Symmetry terms (symmetric inner siblings) are padded to ``S =
  max_subtree_terms`` terms of at most ``K = max_subtree_boxes`` boxes a side; adjacency
  terms (adjacent siblings, one of them inner) compare every leaf of one side with every
  leaf of the other, so they are stored as a flat list of ``P = max_adj_pairs`` leaf pairs,
  each naming its term (at most ``A = max_adj_terms`` terms).

The arrays are host numpy (boxes float64, so ``batch_to_trees`` round-trips exactly);
``jax.jit`` moves them to the device in float32.
"""

from __future__ import annotations

import bisect
from typing import NamedTuple, Sequence

import numpy as np

from jaxstruct.data.semantics import Semantics, label_id, load_semantics
from jaxstruct.shape import EDGE_TYPES, Edge, Node, count_nodes

MAX_EDGE_PARAMS = 7  # ROT_SYM: pivot (3), axis (3), angle; TRANS_SYM 3; REF_SYM 6; ADJ 0
ADJ = EDGE_TYPES.index("ADJ")


class TreeSpec(NamedTuple):
    """Static sizes of a batch (one compiled step per distinct spec)."""

    max_children: int = 10
    max_depth: int = 6  # node depths 0 .. max_depth - 1 (root = 0)
    n_semantics: int = 58  # StructureNet Chair: 57 ids + unused id 0
    max_nodes: int = 32
    level_width: int = 8  # inner nodes per depth level
    max_edges: int = 96
    max_sym_edges: int = 64
    max_adj_edges: int = 64
    max_subtree_terms: int = 16  # subtree symmetry terms
    max_subtree_boxes: int = 8
    max_adj_terms: int = 16  # subtree adjacency terms
    max_adj_pairs: int = 64  # their leaf pairs

    @property
    def n_levels(self) -> int:
        """Depth levels that can hold inner nodes."""
        return max(self.max_depth - 1, 1)


class TreeBatch(NamedTuple):
    """A padded batch of part trees. Index ``-1`` means "none" in every index array."""

    shape_valid: np.ndarray  # (B,) bool: False for padding shapes
    node_exists: np.ndarray  # (B, N) bool
    node_box: np.ndarray  # (B, N, 12) float64
    node_sem: np.ndarray  # (B, N) int32 semantics id (0 for padding)
    node_is_leaf: np.ndarray  # (B, N) bool
    node_parent: np.ndarray  # (B, N) int32
    node_slot: np.ndarray  # (B, N) int32 position among the parent's children
    node_depth: np.ndarray  # (B, N) int32
    node_graph: np.ndarray  # (B, N) int32 flat index of the graph the node owns (inner nodes)
    node_id: np.ndarray  # (B, N) int32 the file's part id
    graph_exists: np.ndarray  # (B, L, W) bool
    graph_node: np.ndarray  # (B, L, W) int32 the owning (parent) node
    graph_children: np.ndarray  # (B, L, W, C) int32 child node per child slot
    edge_exists: np.ndarray  # (B, E) bool
    edge_graph: np.ndarray  # (B, E) int32 flat graph index
    edge_a: np.ndarray  # (B, E) int32 child slot of part_a
    edge_b: np.ndarray  # (B, E) int32 child slot of part_b
    edge_node_a: np.ndarray  # (B, E) int32 node index of part_a
    edge_node_b: np.ndarray  # (B, E) int32 node index of part_b
    edge_type: np.ndarray  # (B, E) int32 index into EDGE_TYPES
    edge_params: np.ndarray  # (B, E, 7) float64, zero padded
    edge_n_params: np.ndarray  # (B, E) int32
    edge_dist: np.ndarray  # (B, E) float64, NaN where the file has no dist
    sym_edges: np.ndarray  # (B, Es) int32 positions of the ROT/TRANS/REF_SYM edges in the edge list
    adj_edges: np.ndarray  # (B, Ea) int32 positions of the ADJ edges
    sub_exists: np.ndarray  # (B, S) bool: subtree symmetry terms
    sub_edge: np.ndarray  # (B, S) int32 the sibling edge the term belongs to
    sub_weight: np.ndarray  # (B, S) float64: (s1 + s2) / 2, the two subtrees' sizes
    sub_nodes_a: np.ndarray  # (B, S, K) int32 boxes of part_a's subtree side
    sub_nodes_b: np.ndarray  # (B, S, K) int32
    adj_exists: np.ndarray  # (B, A) bool: subtree adjacency terms
    adj_pair_term: np.ndarray  # (B, P) int32 the adjacency term of a leaf pair
    adj_pair_a: np.ndarray  # (B, P) int32 leaf of part_a's subtree
    adj_pair_b: np.ndarray  # (B, P) int32 leaf of part_b's subtree

    @property
    def batch_size(self) -> int:
        return self.node_exists.shape[0]


class _FlatNode(NamedTuple):
    node: Node
    path: str
    parent: int
    slot: int
    depth: int
    labels: tuple[str, ...]  # labels from the root down to this node


def _breadth_first(root: Node) -> list[_FlatNode]:
    flat = [_FlatNode(root, root.label, -1, -1, 0, (root.label,))]
    head = 0
    while head < len(flat):
        item = flat[head]
        for slot, child in enumerate(item.node.children):
            flat.append(_FlatNode(child, f"{item.path}/{child.label}[{slot}]", head, slot,
                                  item.depth + 1, item.labels + (child.label,)))
        head += 1
    return flat


class _Structure(NamedTuple):
    """What a tree needs of a spec, plus the per-node facts the arrays are built from."""

    flat: list[_FlatNode]
    child_index: list[list[int]]  # node -> its children's node indices
    level_slot: dict[int, tuple[int, int]]  # inner node -> (level, w)
    descendants: list[list[int]]  # proper descendants, breadth-first
    leaves: list[list[int]]  # leaves of the subtree (the node itself for a leaf)
    sym_terms: list[tuple[int, float, list[int], list[int]]]  # edge, weight, descendants of a, of b
    adj_terms: list[tuple[list[int], list[int]]]  # leaves of a, of b
    max_depth: int
    level_width: int
    max_children: int


def _analyse(root: Node) -> _Structure:
    flat = _breadth_first(root)
    child_index: list[list[int]] = [[] for _ in flat]
    for i, item in enumerate(flat):
        if item.parent >= 0:
            child_index[item.parent].append(i)
    descendants: list[list[int]] = [[] for _ in flat]
    leaves: list[list[int]] = [[] for _ in flat]
    for i in reversed(range(len(flat))):
        if not child_index[i]:
            leaves[i] = [i]
        for c in child_index[i]:
            descendants[i] += [c] + descendants[c]
            leaves[i] += leaves[c]
    level_slot: dict[int, tuple[int, int]] = {}
    per_level: dict[int, int] = {}
    for i, item in enumerate(flat):
        if child_index[i]:
            w = per_level.get(item.depth, 0)
            per_level[item.depth] = w + 1
            level_slot[i] = (item.depth, w)
    sym_terms, adj_terms = [], []
    edge_no = 0
    for i, item in enumerate(flat):
        for edge in item.node.edges:
            kids = child_index[i]
            if 0 <= edge.part_a < len(kids) and 0 <= edge.part_b < len(kids):
                na, nb = kids[edge.part_a], kids[edge.part_b]
                inner_a, inner_b = bool(child_index[na]), bool(child_index[nb])
                if edge.type == "ADJ" and (inner_a or inner_b):
                    adj_terms.append((leaves[na], leaves[nb]))
                elif edge.type != "ADJ" and inner_a and inner_b:
                    weight = (len(descendants[na]) + 1 + len(descendants[nb]) + 1) / 2
                    sym_terms.append((edge_no, weight, descendants[na], descendants[nb]))
            edge_no += 1
    return _Structure(
        flat=flat, child_index=child_index, level_slot=level_slot, descendants=descendants,
        leaves=leaves, sym_terms=sym_terms, adj_terms=adj_terms,
        max_depth=max(item.depth for item in flat) + 1,
        level_width=max([w for d, w in per_level.items() if d > 0], default=0),
        max_children=max(len(c) for c in child_index))


def fit_spec(nodes: Sequence[Node], spec: TreeSpec = TreeSpec()) -> TreeSpec:
    """``spec`` with every size set to the smallest that holds all of ``nodes``.

    ``max_children`` and ``n_semantics`` are kept (they are model sizes, not data sizes).
    """
    stats = [_analyse(n) for n in nodes]
    n_edges, n_adj = zip(*(_edge_counts(s) for s in stats))
    sides = [len(side) for s in stats for t in s.sym_terms for side in t[2:]]
    return spec._replace(
        max_depth=max(s.max_depth for s in stats),
        max_nodes=max(len(s.flat) for s in stats),
        level_width=max(1, max(s.level_width for s in stats)),
        max_edges=max(1, max(n_edges)),
        max_sym_edges=max(1, max(e - a for e, a in zip(n_edges, n_adj))),
        max_adj_edges=max(1, max(n_adj)),
        max_subtree_terms=max(1, max(len(s.sym_terms) for s in stats)),
        max_subtree_boxes=max([1] + sides),
        max_adj_terms=max(1, max(len(s.adj_terms) for s in stats)),
        max_adj_pairs=max(1, max(_adj_pair_count(s) for s in stats)))


def _adj_pair_count(structure: _Structure) -> int:
    return sum(len(a) * len(b) for a, b in structure.adj_terms)


def _edge_counts(structure: _Structure) -> tuple[int, int]:
    """(all edges, ADJ edges) of a tree."""
    types = [e.type for f in structure.flat for e in f.node.edges]
    return len(types), types.count("ADJ")


def _check(structure: _Structure, spec: TreeSpec, sem: Semantics) -> list[int]:
    """Validate against the spec; returns the semantics id of every node."""
    flat = structure.flat
    for i, item in enumerate(flat):
        n_kids = len(item.node.children)
        if n_kids > spec.max_children:
            raise ValueError(f"{item.path}: has {n_kids} children, more than the data loader's "
                             f"limit of {spec.max_children} (TreeSpec.max_children)")
        if item.depth >= spec.max_depth:
            raise ValueError(f"{item.path}: at depth {item.depth}, deeper than the data loader's "
                             f"limit (TreeSpec.max_depth={spec.max_depth}: depths 0..{spec.max_depth - 1})")
        for k, edge in enumerate(item.node.edges):
            if edge.type not in EDGE_TYPES:
                raise ValueError(f"{item.path}: edge {k} has unknown type {edge.type!r}")
            for end in (edge.part_a, edge.part_b):
                if not 0 <= end < n_kids:
                    raise ValueError(f"{item.path}: edge {k} names child {end} of {n_kids}")
            if len(edge.params) > MAX_EDGE_PARAMS:
                raise ValueError(f"{item.path}: edge {k} has {len(edge.params)} params "
                                 f"(at most {MAX_EDGE_PARAMS})")
    for i, (level, w) in structure.level_slot.items():
        if level > 0 and w >= spec.level_width:
            raise ValueError(f"{flat[i].path}: inner node number {w + 1} at depth {level}, more "
                             f"than TreeSpec.level_width={spec.level_width}")
    if len(flat) > spec.max_nodes:
        raise ValueError(f"{flat[0].path}: {len(flat)} nodes, more than TreeSpec.max_nodes="
                         f"{spec.max_nodes} (bucket it with bucket_by_size)")
    n_edges, n_adj = _edge_counts(structure)
    if n_edges > spec.max_edges:
        raise ValueError(f"{flat[0].path}: {n_edges} edges, more than TreeSpec.max_edges={spec.max_edges}")
    for count, kind, field in ((n_adj, "adjacency", "max_adj_edges"), (n_edges - n_adj, "symmetry", "max_sym_edges")):
        if count > getattr(spec, field):
            raise ValueError(f"{flat[0].path}: {count} {kind} edges, more than TreeSpec.{field}={getattr(spec, field)}")
    if len(structure.sym_terms) > spec.max_subtree_terms:
        raise ValueError(f"{flat[0].path}: {len(structure.sym_terms)} subtree symmetry terms, more "
                         f"than TreeSpec.max_subtree_terms={spec.max_subtree_terms}")
    if len(structure.adj_terms) > spec.max_adj_terms:
        raise ValueError(f"{flat[0].path}: {len(structure.adj_terms)} subtree adjacency terms, more "
                         f"than TreeSpec.max_adj_terms={spec.max_adj_terms}")
    if _adj_pair_count(structure) > spec.max_adj_pairs:
        raise ValueError(f"{flat[0].path}: {_adj_pair_count(structure)} subtree adjacency leaf pairs, "
                         f"more than TreeSpec.max_adj_pairs={spec.max_adj_pairs}")
    for _, _, side_a, side_b in structure.sym_terms:
        for side in (side_a, side_b):
            if len(side) > spec.max_subtree_boxes:
                raise ValueError(f"{flat[side[0]].path}: its subtree term side has {len(side)} boxes, "
                                 f"more than TreeSpec.max_subtree_boxes={spec.max_subtree_boxes}")
    if sem.n_semantics != spec.n_semantics:
        raise ValueError(f"TreeSpec.n_semantics={spec.n_semantics} but the semantics table has "
                         f"{sem.n_semantics}")
    return [label_id(sem, item.labels[:-1], item.node.label) for item in flat]


def _empty_batch(batch_size: int, spec: TreeSpec) -> TreeBatch:
    b, n, c = batch_size, spec.max_nodes, spec.max_children
    lv, w, e = spec.n_levels, spec.level_width, spec.max_edges
    s, k, p = spec.max_subtree_terms, spec.max_subtree_boxes, spec.max_adj_pairs

    def full(shape, value, dtype):
        return np.full(shape, value, dtype=dtype)

    return TreeBatch(
        shape_valid=full((b,), False, bool),
        node_exists=full((b, n), False, bool), node_box=full((b, n, 12), 0.0, np.float64),
        node_sem=full((b, n), 0, np.int32), node_is_leaf=full((b, n), False, bool),
        node_parent=full((b, n), -1, np.int32), node_slot=full((b, n), -1, np.int32),
        node_depth=full((b, n), -1, np.int32), node_graph=full((b, n), -1, np.int32),
        node_id=full((b, n), 0, np.int32),
        graph_exists=full((b, lv, w), False, bool), graph_node=full((b, lv, w), -1, np.int32),
        graph_children=full((b, lv, w, c), -1, np.int32),
        edge_exists=full((b, e), False, bool), edge_graph=full((b, e), -1, np.int32),
        edge_a=full((b, e), -1, np.int32), edge_b=full((b, e), -1, np.int32),
        edge_node_a=full((b, e), -1, np.int32), edge_node_b=full((b, e), -1, np.int32),
        edge_type=full((b, e), 0, np.int32), edge_params=full((b, e, MAX_EDGE_PARAMS), 0.0, np.float64),
        edge_n_params=full((b, e), 0, np.int32), edge_dist=full((b, e), np.nan, np.float64),
        sym_edges=full((b, spec.max_sym_edges), -1, np.int32), adj_edges=full((b, spec.max_adj_edges), -1, np.int32),
        sub_exists=full((b, s), False, bool), sub_edge=full((b, s), -1, np.int32),
        sub_weight=full((b, s), 0.0, np.float64),
        sub_nodes_a=full((b, s, k), -1, np.int32), sub_nodes_b=full((b, s, k), -1, np.int32),
        adj_exists=full((b, spec.max_adj_terms), False, bool), adj_pair_term=full((b, p), -1, np.int32), adj_pair_a=full((b, p), -1, np.int32),
        adj_pair_b=full((b, p), -1, np.int32))


def _fill_shape(out: TreeBatch, b: int, structure: _Structure, sem_ids: list[int], spec: TreeSpec) -> None:
    flat, width = structure.flat, spec.level_width
    out.shape_valid[b] = True
    for i, item in enumerate(flat):
        out.node_exists[b, i] = True
        out.node_box[b, i] = np.asarray(item.node.box, dtype=np.float64)
        out.node_sem[b, i] = sem_ids[i]
        out.node_is_leaf[b, i] = not structure.child_index[i]
        out.node_parent[b, i] = item.parent
        out.node_slot[b, i] = item.slot
        out.node_depth[b, i] = item.depth
        out.node_id[b, i] = item.node.id
    edge_no = 0
    for i, (level, w) in structure.level_slot.items():
        kids = structure.child_index[i]
        out.node_graph[b, i] = level * width + w
        out.graph_exists[b, level, w] = True
        out.graph_node[b, level, w] = i
        out.graph_children[b, level, w, :len(kids)] = kids
        for edge in flat[i].node.edges:
            out.edge_exists[b, edge_no] = True
            out.edge_graph[b, edge_no] = level * width + w
            out.edge_a[b, edge_no], out.edge_b[b, edge_no] = edge.part_a, edge.part_b
            out.edge_node_a[b, edge_no], out.edge_node_b[b, edge_no] = kids[edge.part_a], kids[edge.part_b]
            out.edge_type[b, edge_no] = EDGE_TYPES.index(edge.type)
            out.edge_params[b, edge_no, :len(edge.params)] = edge.params
            out.edge_n_params[b, edge_no] = len(edge.params)
            if edge.dist is not None:
                out.edge_dist[b, edge_no] = edge.dist
            edge_no += 1
    is_adj = out.edge_type[b, :edge_no] == ADJ
    for positions, target in ((np.flatnonzero(~is_adj), out.sym_edges), (np.flatnonzero(is_adj), out.adj_edges)):
        target[b, :len(positions)] = positions
    # Edges were numbered in breadth-first node order above and in _analyse alike.
    for t, (edge, weight, side_a, side_b) in enumerate(structure.sym_terms):
        out.sub_exists[b, t] = True
        out.sub_edge[b, t] = edge
        out.sub_weight[b, t] = weight
        out.sub_nodes_a[b, t, :len(side_a)] = side_a
        out.sub_nodes_b[b, t, :len(side_b)] = side_b
    out.adj_exists[b, :len(structure.adj_terms)] = True
    pairs = [(t, a, c) for t, (side_a, side_b) in enumerate(structure.adj_terms) for a in side_a for c in side_b]
    for k, (t, a, c) in enumerate(pairs):
        out.adj_pair_term[b, k], out.adj_pair_a[b, k], out.adj_pair_b[b, k] = t, a, c


def trees_to_batch(nodes: Sequence[Node], spec: TreeSpec, sem: Semantics | None = None,
                   batch_size: int | None = None) -> TreeBatch:
    """Pad ``nodes`` into one batch; ``batch_size`` (>= len(nodes)) adds invalid padding shapes.

    Raises ``ValueError`` naming the node path for a tree the spec cannot hold (more than
    ``max_children`` children, deeper than ``max_depth``, ...) or an unknown label.
    """
    sem = load_semantics() if sem is None else sem
    batch_size = len(nodes) if batch_size is None else batch_size
    if not nodes or batch_size < len(nodes):
        raise ValueError(f"need 1 to batch_size={batch_size} trees, got {len(nodes)}")
    out = _empty_batch(batch_size, spec)
    for b, root in enumerate(nodes):
        structure = _analyse(root)
        _fill_shape(out, b, structure, _check(structure, spec, sem), spec)
    return out


def batch_to_trees(batch: TreeBatch, sem: Semantics | None = None) -> list[Node]:
    """The valid shapes of a batch as ``Node`` trees (inverse of ``trees_to_batch``)."""
    sem = load_semantics() if sem is None else sem
    host = TreeBatch(*(np.asarray(a) for a in batch))
    trees = []
    for b in np.flatnonzero(host.shape_valid):
        kids: dict[int, list[int]] = {}
        for i in np.flatnonzero(host.node_exists[b]):
            if host.node_parent[b, i] >= 0:
                kids.setdefault(int(host.node_parent[b, i]), []).append(int(i))
        edges: dict[int, list[Edge]] = {}
        for e in np.flatnonzero(host.edge_exists[b]):
            dist = float(host.edge_dist[b, e])
            edges.setdefault(int(host.edge_graph[b, e]), []).append(Edge(
                part_a=int(host.edge_a[b, e]), part_b=int(host.edge_b[b, e]),
                type=EDGE_TYPES[int(host.edge_type[b, e])],
                params=tuple(float(v) for v in host.edge_params[b, e, :host.edge_n_params[b, e]]),
                dist=None if np.isnan(dist) else dist))

        def build(i: int) -> Node:
            children = tuple(build(c) for c in sorted(kids.get(i, []), key=lambda c: host.node_slot[b, c]))
            node_edges = tuple(edges.get(int(host.node_graph[b, i]), [])) if children else ()
            return Node(id=int(host.node_id[b, i]), label=sem.label(int(host.node_sem[b, i])),
                        box=np.array(host.node_box[b, i], dtype=np.float64), children=children,
                        edges=node_edges, has_children_key=bool(children), has_edges_key=bool(node_edges))

        trees.append(build(0))
    return trees


def bucket_by_size(nodes: Sequence[Node], bucket_sizes: Sequence[int]) -> dict[int, list[int]]:
    """Shape indices grouped by the smallest bucket size (node count) that holds them.

    Only non-empty buckets appear, in increasing size. Raises ``ValueError`` for a shape
    larger than every bucket.
    """
    sizes = sorted(set(int(s) for s in bucket_sizes))
    if not sizes:
        raise ValueError("no bucket sizes given")
    buckets: dict[int, list[int]] = {}
    for i, root in enumerate(nodes):
        n = count_nodes(root)
        k = bisect.bisect_left(sizes, n)
        if k == len(sizes):
            raise ValueError(f"shape {i} ({root.label}) has {n} nodes, more than the largest "
                             f"bucket size {sizes[-1]}")
        buckets.setdefault(sizes[k], []).append(i)
    return {s: buckets[s] for s in sizes if s in buckets}
