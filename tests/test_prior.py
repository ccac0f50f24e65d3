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
