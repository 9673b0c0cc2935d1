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


def test_discounted_returns_follow_each_env_across_batches_and_restart_after_done():
    """The per-env trace against a step-by-step loop (SB3's VecNormalize), over two batches."""
    rng = np.random.default_rng(1)
    gamma, envs = 0.9, 3
    batches = [(rng.normal(size=(5, envs)).astype(np.float32), (rng.random((5, envs)) < 0.3).astype(np.float32))
               for _ in range(2)]
    rs = normalization.init_returns(envs)
    for reward, done in batches:
        rs = normalization.update_returns(rs, jnp.asarray(reward), jnp.asarray(done), gamma)
    trace, seen = np.zeros(envs), []
    for reward, done in batches:
        for r, d in zip(reward, done):
            trace = trace * gamma + r
            seen.append(trace.copy())
            trace = trace * (1 - d)
    np.testing.assert_allclose(rs.trace, trace, rtol=1e-5, atol=1e-6)
    seen = np.concatenate(seen)
    np.testing.assert_allclose(rs.stats.count, seen.size)
    np.testing.assert_allclose(rs.stats.std[0], seen.std(), rtol=1e-4)
    # rewards are divided by that spread (not centred) and clipped
    r = jnp.array([1.0, -1.0, 1e6])
    np.testing.assert_allclose(normalization.scale_rewards(rs, r), [1 / seen.std(), -1 / seen.std(), 10.0], rtol=1e-4)
    fresh = normalization.init_returns(envs)
    np.testing.assert_allclose(normalization.scale_rewards(fresh, r[:2]), r[:2])  # identity before any data
