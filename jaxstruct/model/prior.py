"""The latent distribution new shapes are drawn from.

StructureNet samples z ~ N(0, I). With the KL weight it trains at (0.05), the training shapes'
aggregate posterior q(z) = mean_x q(z | x) stays far from N(0, I): draws from the standard prior
land where no training code lies and decode to shapes with missing parts. ``fit_gaussian`` is the
Gaussian with q(z)'s mean and covariance (ex-post density estimation, as in Ghosh et al. 2020,
"From variational to deterministic autoencoders"); ``standard`` is StructureNet's N(0, I).
Both are a ``LatentGaussian``. ``aggregate_posterior`` is q(z) itself, a ``LatentMixture`` of
the training shapes' posteriors: the latents the decoder was trained on (and the physics loss's
``posterior`` decodings scored), where a Gaussian's draws also fall between them. ``draw``
draws from any of them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# added to the covariance's diagonal before its Cholesky factor (an all-equal set of codes)
_JITTER = 1e-6


class LatentGaussian(NamedTuple):
    """N(mean, scale_tril @ scale_tril.T) over latents of size F."""

    mean: np.ndarray           # (F,) float64
    scale_tril: np.ndarray     # (F, F) float64, lower triangular


def standard(feature_size: int) -> LatentGaussian:
    """N(0, I): StructureNet's prior."""
    return LatentGaussian(np.zeros(feature_size), np.eye(feature_size))


def fit_gaussian(mu: np.ndarray, logvar: np.ndarray) -> LatentGaussian:
    """The Gaussian with the aggregate posterior's first two moments.

    mu, logvar: (N, F), the posteriors q(z | x_i) = N(mu_i, diag(exp(logvar_i))) of N shapes.
    Their mixture has mean ``mean(mu)`` and covariance ``Cov(mu) + diag(mean(exp(logvar)))``
    (the spread of the means plus the mean spread within a posterior)."""
    mu, logvar = np.asarray(mu, np.float64), np.asarray(logvar, np.float64)
    if mu.ndim != 2 or mu.shape != logvar.shape or len(mu) < 2:
        raise ValueError(f"fit_gaussian needs (N >= 2, F) means and log-variances (got {mu.shape}, {logvar.shape})")
    mean = mu.mean(axis=0)
    centred = mu - mean
    cov = centred.T @ centred / len(mu) + np.diag(np.exp(logvar).mean(axis=0) + _JITTER)
    return LatentGaussian(mean, np.linalg.cholesky(cov))


class LatentMixture(NamedTuple):
    """The equal-weight mixture of N diagonal Gaussians N(mean_i, diag(scale_i^2)) over latents of size F."""

    mean: np.ndarray           # (N, F) float64
    scale: np.ndarray          # (N, F) float64


def aggregate_posterior(mu: np.ndarray, logvar: np.ndarray) -> LatentMixture:
    """q(z) = mean_i q(z | x_i) of N shapes' posteriors, mu and logvar (N, F) each."""
    mu, logvar = np.asarray(mu, np.float64), np.asarray(logvar, np.float64)
    if mu.ndim != 2 or mu.shape != logvar.shape or len(mu) < 1:
        raise ValueError(f"aggregate_posterior needs (N >= 1, F) means and log-variances (got {mu.shape}, {logvar.shape})")
    return LatentMixture(mu, np.exp(0.5 * logvar))


def draw(prior: LatentGaussian | LatentMixture, eps: np.ndarray, pick: np.ndarray | None = None) -> np.ndarray:
    """Latents (n, F) float32 for standard normal draws eps (n, F).

    A ``LatentGaussian``: ``mean + eps @ scale_tril.T``, so one eps gives corresponding draws
    from any two Gaussians. A ``LatentMixture`` also needs pick (n,), uniform in [0, 1): draw k
    takes component ``floor(pick_k N)``, ``mean_j + scale_j * eps_k``."""
    eps = np.asarray(eps, np.float64)
    if isinstance(prior, LatentGaussian):
        return (prior.mean + eps @ prior.scale_tril.T).astype(np.float32)
    if pick is None:
        raise ValueError("drawing from a LatentMixture needs pick, one uniform number a draw")
    n_components = len(prior.mean)
    rows = np.minimum((np.asarray(pick, np.float64) * n_components).astype(np.int64), n_components - 1)
    return (prior.mean[rows] + prior.scale[rows] * eps).astype(np.float32)
