"""Is the latent used? Posterior statistics and structure diversity (NumPy only).

A collapsed VAE has a posterior equal to the prior for every shape: per-dimension KL near 0,
posterior means that do not move between shapes, and decodings that look alike. These are
the numbers that show it (or its absence).
"""

from __future__ import annotations

from collections import Counter
from typing import Sequence

import numpy as np

from jaxstruct.shape import Node

ACTIVE_KL_NATS = 0.01  # a latent dimension is "active" when its mean KL exceeds this
ACTIVE_UNIT_VARIANCE = 0.01  # Burda et al. 2016: active when Var over shapes of E[z_d | x] exceeds this


def kl_per_dimension(mu: np.ndarray, logvar: np.ndarray) -> np.ndarray:
    """KL(q(z|x) || N(0, I)) in nats per shape and dimension: (n, F), (n, F) -> (n, F).

    ``0.5 (mu² + σ² - 1 - log σ²)``; StructureNet's training term is twice its sum.
    """
    mu, logvar = np.asarray(mu, np.float64), np.asarray(logvar, np.float64)
    return 0.5 * (np.square(mu) + np.exp(logvar) - 1.0 - logvar)


def pairwise_posterior_kl(mu: np.ndarray, logvar: np.ndarray) -> np.ndarray:
    """KL(q(z|x_i) || q(z|x_j)) in nats between the diagonal Gaussian posteriors (n, F) of n
    shapes: (n, n), zero on the diagonal. How well a code drawn for one shape tells it from
    another: a collapsed posterior has every entry near 0, whatever its KL to the prior."""
    mu, logvar = np.asarray(mu, np.float64), np.asarray(logvar, np.float64)
    inv_var = np.exp(-logvar)
    var_ratio = np.exp(logvar)[:, None, :] * inv_var[None, :, :]
    mahalanobis = np.square(mu[None, :, :] - mu[:, None, :]) * inv_var[None, :, :]
    return 0.5 * np.sum(var_ratio + mahalanobis - 1 + logvar[None, :, :] - logvar[:, None, :], axis=-1)


def posterior_statistics(mu: np.ndarray, logvar: np.ndarray, threshold: float = ACTIVE_KL_NATS) -> dict:
    """Summary of posteriors (n, F) of n shapes.

    Keys: ``kl_nats`` (mean over shapes of the summed KL), ``active_dims`` (dimensions whose
    mean KL exceeds ``threshold`` nats; a posterior offset shared by all shapes counts here),
    ``active_units`` (dimensions whose posterior mean varies across the shapes with variance
    above 0.01, Burda et al. 2016: only these can tell shapes apart), ``mu_spread`` (RMS over dimensions of the standard
    deviation of mu across the shapes), ``mean_sigma`` (mean posterior standard deviation),
    ``mean_pairwise_mu_distance`` (mean Euclidean distance between two shapes' means),
    ``min_pairwise_kl`` / ``median_pairwise_kl`` (nats, ``pairwise_posterior_kl`` over ordered
    pairs of distinct shapes; 0 for one shape), and ``kl_per_dim`` (F floats, mean over shapes).
    """
    kl = kl_per_dimension(mu, logvar)
    per_dim = kl.mean(axis=0)
    mu = np.asarray(mu, np.float64)
    n = mu.shape[0]
    if n > 1:
        sq = np.sum(np.square(mu[:, None, :] - mu[None, :, :]), -1)
        pairwise = float(np.sqrt(sq)[np.triu_indices(n, 1)].mean())
        between = pairwise_posterior_kl(mu, logvar)[~np.eye(n, dtype=bool)]
        min_kl, median_kl = float(between.min()), float(np.median(between))
    else:
        pairwise = min_kl = median_kl = 0.0
    return {"n_shapes": int(n), "kl_nats": float(kl.sum(axis=1).mean()),
            "active_dims": int(np.sum(per_dim > threshold)), "active_threshold_nats": threshold,
            "active_units": int(np.sum(np.var(mu, axis=0) > ACTIVE_UNIT_VARIANCE)),
            "mu_spread": float(np.sqrt(np.mean(np.var(mu, axis=0)))),
            "mean_sigma": float(np.mean(np.exp(0.5 * np.asarray(logvar, np.float64)))),
            "mean_pairwise_mu_distance": pairwise, "min_pairwise_kl": min_kl, "median_pairwise_kl": median_kl,
            "kl_per_dim": per_dim.tolist()}


def structure_signature(node: Node) -> tuple:
    """A hashable description of a hierarchy's structure, independent of boxes and child order:
    ``(label, sorted child signatures, sorted edges as (label, label, type))``; an edge's two
    labels are sorted too (StructureNet's relations hold both ways)."""
    kids = tuple(sorted(structure_signature(c) for c in node.children))
    labels = [c.label for c in node.children]
    edges = tuple(sorted((*sorted((labels[e.part_a], labels[e.part_b])), e.type) for e in node.edges
                         if 0 <= e.part_a < len(labels) and 0 <= e.part_b < len(labels)))
    return (node.label, kids, edges)


def part_tree_signature(node: Node) -> tuple:
    """``structure_signature`` without the edges: which labelled parts, how nested, ``(label,
    sorted child signatures)``. Two decodings that differ only in a predicted edge share it."""
    return (node.label, tuple(sorted(part_tree_signature(c) for c in node.children)))


def structure_counts(trees: Sequence[Node], signature=structure_signature) -> Counter:
    """How many of ``trees`` share each ``signature`` (default: the structure, edges included)."""
    return Counter(signature(t) for t in trees)


def structure_diversity(samples: Sequence[Node], references: Sequence[Node] | None = None) -> dict:
    """``distinct_structures`` among the samples, the share of the most common one, and (with
    references) how many sample structures occur among the references'; the same for the part
    trees (``part_tree_signature``: the structure without edges)."""
    counts = structure_counts(samples)
    trees = structure_counts(samples, part_tree_signature)
    out = {"distinct_structures": len(counts),
           "most_common_structure_share": max(counts.values()) / max(len(samples), 1) if counts else 0.0,
           "distinct_part_trees": len(trees)}
    if references is not None:
        known = set(structure_counts(references))
        known_trees = set(structure_counts(references, part_tree_signature))
        out["reference_structures"] = len(known)
        out["samples_with_reference_structure"] = int(sum(v for k, v in counts.items() if k in known))
        out["samples_with_reference_part_tree"] = int(sum(v for k, v in trees.items() if k in known_trees))
    return out
