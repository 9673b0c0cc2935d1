import jax.numpy as jnp
import numpy as np

from rl_jax import normalization


def test_merged_statistics_equal_one_pass():
    rng = np.random.default_rng(0)
    chunks = [rng.normal(3.0, 2.0, size=(n, 4)).astype(np.float32) for n in (5, 17, 1, 40)]
    stats = normalization.init(4)
    for c in chunks:
        stats = normalization.update(stats, jnp.asarray(c))
    full = np.concatenate(chunks)
    np.testing.assert_allclose(stats.count, len(full))
    np.testing.assert_allclose(stats.mean, full.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats.variance, full.var(0), rtol=1e-4)


def test_normalize_identity_before_data_and_clipped_after():
    stats = normalization.init(2)
    x = jnp.array([3.0, -4.0])
    np.testing.assert_allclose(normalization.normalize(stats, x), x)
    stats = normalization.update(stats, jnp.array([[0.0, 0.0], [2.0, 2.0]]))  # mean 1, std 1
    np.testing.assert_allclose(normalization.normalize(stats, jnp.array([3.0, 100.0])), [2.0, 10.0], rtol=1e-5)
