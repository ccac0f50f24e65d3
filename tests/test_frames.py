"""Box frames (jaxstruct.frames): the numpy and JAX constructions agree, and are rotations."""
import jax
import jax.numpy as jnp
import numpy as np

from jaxstruct.frames import box_rotations, box_rotations_jax


def _random_boxes(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.normal(size=(n, 3)), rng.uniform(0.1, 2.0, size=(n, 3)),
                           rng.normal(size=(n, 3)) * 3, rng.normal(size=(n, 3))], axis=1)


def test_numpy_and_jax_frames_agree_and_are_right_handed_rotations():
    boxes = _random_boxes(64)
    traced = np.asarray(jax.jit(box_rotations_jax)(jnp.asarray(boxes, jnp.float64)))  # x64: conftest
    assert traced.dtype == np.float64
    host = box_rotations(boxes)
    np.testing.assert_allclose(traced, host, atol=1e-14)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", host, host), np.broadcast_to(np.eye(3), (64, 3, 3)),
                               atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(host), 1.0, atol=1e-14)
    # x keeps the stored direction; y lies in the plane of the stored x and y, on y's side
    x_stored, y_stored = boxes[:, 6:9], boxes[:, 9:12]
    np.testing.assert_allclose(host[:, :, 0], x_stored / np.linalg.norm(x_stored, axis=1, keepdims=True),
                               atol=1e-15)
    assert np.all(np.einsum("ni,ni->n", host[:, :, 1], y_stored) > 0)
    np.testing.assert_allclose(np.einsum("ni,ni->n", host[:, :, 2], y_stored), 0.0, atol=1e-12)


def test_batch_shape_is_kept():
    boxes = _random_boxes(6).reshape(2, 3, 12)
    assert box_rotations(boxes).shape == (2, 3, 3, 3)
    np.testing.assert_allclose(box_rotations(boxes)[1, 2], box_rotations(boxes[1, 2]), atol=0)
    assert box_rotations_jax(jnp.asarray(boxes)).shape == (2, 3, 3, 3)


def test_degenerate_host_boxes_still_get_a_rotation():
    box = np.zeros(12)
    np.testing.assert_allclose(box_rotations(box), np.eye(3), atol=0)  # x falls back to +x
    box[6:9] = [0.0, 2.0, 0.0]
    box[9:12] = [0.0, -5.0, 0.0]  # y parallel to x: any unit vector orthogonal to x
    rotation = box_rotations(box)
    np.testing.assert_allclose(rotation[:, 0], [0.0, 1.0, 0.0], atol=0)
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0, atol=1e-15)


def test_jax_frames_have_finite_gradients_at_padding_boxes():
    grad = jax.grad(lambda b: jnp.sum(box_rotations_jax(b) * jnp.arange(9.0).reshape(3, 3)))(jnp.zeros(12))
    assert np.all(np.isfinite(np.asarray(grad)))
