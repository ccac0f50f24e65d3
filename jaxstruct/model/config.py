"""The model's static configuration (hashable, so it can close over jitted functions)."""

from __future__ import annotations

import dataclasses
from typing import Any


INIT_SCHEMES = ("he", "torch")  # layers.init_dense
BOX_POINTS_BACKWARDS = ("autodiff", "matmul")  # boxes.box_points


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes, loss weights and decoding thresholds; defaults are StructureNet's box VAE.

    StructureNet facts (code/config.py, code/model_box.py, code/train_box.py):
    feature/hidden 256, 10 children, 2 encoder and 2 decoder GNN iterations, max pooling
    over children, mean over edges; loss weights box 20, anchor 10, leaf 1, exists 1,
    semantic 0.1, edge_exists 1, kldiv 0.05, sym 1, adj 1; unused child boxes are pulled to
    zero size with weight 0.01 (inside the box loss); existence/edge thresholds 0.5
    (``sigmoid > 0.5``); a node is a leaf where its leaf logit > 0.
    """

    feature_size: int = 256
    hidden_size: int = 256
    max_children: int = 10
    max_depth: int = 6  # free decoding: nodes at depth max_depth - 1 are leaves
    n_semantics: int = 58
    n_edge_types: int = 4  # ADJ, ROT_SYM, TRANS_SYM, REF_SYM
    num_gnn_iterations: int = 2
    num_dec_gnn_iterations: int = 2
    # decoder message passing: at most this many predicted edges per child graph, on average
    # over a shape's graphs of a level, the most confident kept (StructureNet: all, C * C * T)
    message_edges_per_graph: int = 16
    variational: bool = True
    # parameter init of the encoder / decoder layers: "he" keeps shapes apart through the
    # encoder's ReLU stack, "torch" is StructureNet's nn.Linear default (see layers.init_dense)
    encoder_init: str = "torch"
    decoder_init: str = "torch"
    # free bits: each latent dimension's KL (nats, batch mean) counts at least this much, so
    # the optimiser gains nothing by pushing a dimension below it (0: StructureNet's plain KL)
    kl_free_nats: float = 0.0
    # initial log-variance of the posterior: the logvar head's bias starts at this value, its
    # weights scaled to 1/10 (None: the head is initialised as every other layer, StructureNet's).
    # A negative value starts training close to an autoencoder: with sigma ~ 1 at init the
    # sampling noise swamps the small differences between chairs' means, so the decoder learns
    # to ignore z before the encoder has learnt to separate shapes
    posterior_logvar_init: float | None = None
    loss_weight_box: float = 20.0
    loss_weight_anchor: float = 10.0
    loss_weight_leaf: float = 1.0
    loss_weight_exists: float = 1.0
    loss_weight_semantic: float = 0.1
    loss_weight_edge_exists: float = 1.0
    loss_weight_kldiv: float = 0.05  # the KL β
    loss_weight_sym: float = 1.0
    loss_weight_adj: float = 1.0
    unused_box_weight: float = 0.01
    # the teacher-forced matching of ground-truth children to slots weighs the existence loss it
    # decides beside the box loss (``decoder.match_children``); False: StructureNet's box cost.
    # With the box cost alone a slot trained not to exist whose box drifts near a child's takes
    # it: on the three chairs of the overfit test, children change slot in 49 % of the steps and
    # every jump of the loss by more than 5 follows one, so the loss stops falling near 12
    match_existence: bool = False
    exists_threshold: float = 0.5
    edge_threshold: float = 0.5
    leaf_threshold: float = 0.5
    decode_max_nodes: int = 64  # free decoding budget per shape
    decode_level_width: int = 16  # free decoding: inner nodes expanded per depth level
    semantics_path: str | None = None  # None: the packaged chair table
    # the arithmetic of the box samples' gradient in the training losses (boxes.box_points):
    # "autodiff", or "matmul", the same gradient to float rounding and a faster step on CPU. A
    # training is chaotic in its rounding, so the two train different models from one seed.
    box_points_backward: str = "autodiff"

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ModelConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown model config keys: {', '.join(unknown)}")
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def loss_weights(self) -> dict[str, float]:
        return {"box": self.loss_weight_box, "anchor": self.loss_weight_anchor,
                "leaf": self.loss_weight_leaf, "exists": self.loss_weight_exists,
                "semantic": self.loss_weight_semantic, "edge_exists": self.loss_weight_edge_exists,
                "kldiv": self.loss_weight_kldiv, "sym": self.loss_weight_sym,
                "adj": self.loss_weight_adj}
