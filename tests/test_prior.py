"""The latent priors new shapes are drawn from (``jaxstruct.model.prior``): analytic moments."""

import numpy as np
import pytest

from jaxstruct.model import prior


def test_fitted_gaussian_has_the_mixtures_mean_and_variance():
    # two 1-D posteriors N(-1, 0.25) and N(3, 0.25): the mixture's mean 1 and variance 4 + 0.25
    fitted = prior.fit_gaussian(np.array([[-1.0], [3.0]]), np.log(np.array([[0.25], [0.25]])))
    np.testing.assert_allclose(fitted.mean, [1.0])
    np.testing.assert_allclose(fitted.scale_tril @ fitted.scale_tril.T, [[4.25]], rtol=1e-6)


def test_fitted_gaussian_keeps_correlations_between_dimensions():
    # means on the line z1 = 2 z0 are perfectly correlated; the posteriors' variances add a diagonal
    mu = np.array([[-1.0, -2.0], [0.0, 0.0], [1.0, 2.0]])
    logvar = np.log(np.array([[0.1, 0.2], [0.1, 0.2], [0.1, 0.2]]))
    fitted = prior.fit_gaussian(mu, logvar)
    cov = np.array([[2 / 3, 4 / 3], [4 / 3, 8 / 3]]) + np.diag([0.1, 0.2])
    np.testing.assert_allclose(fitted.scale_tril @ fitted.scale_tril.T, cov, rtol=1e-5)
    assert np.allclose(np.triu(fitted.scale_tril, 1), 0)


def test_draws_have_the_priors_moments_and_standard_is_the_identity():
    rng = np.random.default_rng(0)
    eps = rng.standard_normal((200_000, 2))
    np.testing.assert_array_equal(prior.draw(prior.standard(2), eps), eps.astype(np.float32))
    gaussian = prior.LatentGaussian(np.array([1.0, -2.0]), np.array([[2.0, 0.0], [1.5, 0.5]]))
    z = prior.draw(gaussian, eps)
    assert z.dtype == np.float32 and z.shape == (200_000, 2)
    np.testing.assert_allclose(z.mean(axis=0), [1.0, -2.0], atol=0.02)
    np.testing.assert_allclose(np.cov(z.T), [[4.0, 3.0], [3.0, 2.5]], rtol=0.02)


def test_fit_gaussian_rejects_a_single_shape():
    with pytest.raises(ValueError, match="N >= 2"):
        prior.fit_gaussian(np.zeros((1, 3)), np.zeros((1, 3)))


def test_aggregate_posterior_draws_from_the_picked_posterior_and_has_the_fitted_moments():
    mu = np.array([[-1.0, -2.0], [0.0, 0.0], [1.0, 2.0]])
    logvar = np.log(np.array([[0.1, 0.2], [0.3, 0.1], [0.2, 0.4]]))
    mixture = prior.aggregate_posterior(mu, logvar)
    np.testing.assert_allclose(mixture.scale, np.exp(0.5 * logvar))
    eps = np.array([[1.0, -1.0], [0.5, 2.0], [-1.0, 0.0], [2.0, 1.0]])
    pick = np.array([0.0, 0.34, 0.999, 0.5])  # components 0, 1, 2, 1
    z = prior.draw(mixture, eps, pick)
    rows = [0, 1, 2, 1]
    np.testing.assert_allclose(z, mu[rows] + np.exp(0.5 * logvar[rows]) * eps, rtol=1e-6)
    # the mixture's draws have the moments the fitted Gaussian matches
    rng = np.random.default_rng(1)
    n = 400_000
    z = prior.draw(mixture, rng.standard_normal((n, 2)), rng.uniform(size=n))
    fitted = prior.fit_gaussian(mu, logvar)
    np.testing.assert_allclose(z.mean(axis=0), fitted.mean, atol=0.01)
    np.testing.assert_allclose(np.cov(z.T), fitted.scale_tril @ fitted.scale_tril.T, rtol=0.02, atol=0.005)
    with pytest.raises(ValueError, match="needs pick"):
        prior.draw(mixture, eps)
