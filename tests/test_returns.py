import jax.numpy as jnp
import numpy as np
import pytest

from rl_jax.returns import gae


def numpy_gae(r, v, v_next, term, trunc, gamma, lam):
    """Reference: walk backwards one env at a time, episode by episode."""
    T, B = r.shape
    adv = np.zeros((T, B))
    for b in range(B):
        a_next = 0.0
        for t in reversed(range(T)):
            done = term[t, b] or trunc[t, b]
            if done:
                a_next = 0.0  # step t+1 belongs to the next episode
            bootstrap = 0.0 if term[t, b] else gamma * v_next[t, b]
            delta = r[t, b] + bootstrap - v[t, b]
            adv[t, b] = delta + gamma * lam * a_next
            a_next = adv[t, b]
    return adv, adv + v


def test_gae_matches_numpy_with_mixed_termination_and_truncation():
    rng = np.random.default_rng(0)
    T, B = 12, 5
    r = rng.normal(size=(T, B))
    v = rng.normal(size=(T, B))
    v_next = rng.normal(size=(T, B))
    term = rng.random((T, B)) < 0.15
    trunc = (rng.random((T, B)) < 0.15) & ~term
    assert term.any() and trunc.any()
    done = term | trunc
    adv, ret = gae(jnp.array(r), jnp.array(v), jnp.array(v_next), jnp.array(term, jnp.float32),
                   jnp.array(done, jnp.float32), 0.97, 0.9)
    ref_adv, ref_ret = numpy_gae(r, v, v_next, term, trunc, 0.97, 0.9)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-5)


def test_gae_hand_computed():
    # One env, 3 steps, γ = 0.5, λ = 0.5. Step 1 is truncated (bootstraps from V(s'_1) = 4),
    # step 2 terminates (no bootstrap).
    r = jnp.array([[1.0], [2.0], [3.0]])
    v = jnp.array([[1.0], [1.0], [1.0]])
    v_next = jnp.array([[2.0], [4.0], [8.0]])
    term = jnp.array([[0.0], [0.0], [1.0]])
    done = jnp.array([[0.0], [1.0], [1.0]])
    adv, ret = gae(r, v, v_next, term, done, 0.5, 0.5)
    # δ2 = 3 - 1 = 2;  A2 = 2
    # δ1 = 2 + 0.5*4 - 1 = 3;  A1 = 3 (done cuts the recursion)
    # δ0 = 1 + 0.5*2 - 1 = 1;  A0 = 1 + 0.25*3 = 1.75
    np.testing.assert_allclose(adv[:, 0], [1.75, 3.0, 2.0], rtol=1e-6)
    np.testing.assert_allclose(ret[:, 0], [2.75, 4.0, 3.0], rtol=1e-6)


@pytest.mark.parametrize("lam", [0.0, 1.0])
def test_gae_limits(lam):
    rng = np.random.default_rng(1)
    T, B = 6, 3
    r, v, v_next = (rng.normal(size=(T, B)) for _ in range(3))
    v_next[:-1] = v[1:]  # no episode ends: V(s'_t) is V(s_{t+1})
    zeros = jnp.zeros((T, B))
    adv, _ = gae(jnp.array(r), jnp.array(v), jnp.array(v_next), zeros, zeros, 0.9, lam)
    if lam == 0.0:  # one-step TD error
        np.testing.assert_allclose(adv, r + 0.9 * v_next - v, rtol=1e-5, atol=1e-6)
    else:  # Monte Carlo return to the end of the batch, bootstrapped at the last step
        ret = np.zeros((T, B))
        g = v_next[-1]
        for t in reversed(range(T)):
            g = r[t] + 0.9 * g
            ret[t] = g
        np.testing.assert_allclose(adv, ret - v, rtol=1e-5, atol=1e-5)
