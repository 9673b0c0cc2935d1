import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rl_jax import distributions, losses

# Four samples with ratios e^{logp - logp_old} = [1.5, 0.5, 1.1, 0.9] and advantages [1, 1, -2, -1].
LOGP_OLD = jnp.zeros(4)
RATIO = jnp.array([1.5, 0.5, 1.1, 0.9])
LOGP = jnp.log(RATIO)
ADV = jnp.array([1.0, 1.0, -2.0, -1.0])
KL = jnp.array([0.1, 0.2, 0.3, 0.4])


def test_clip_objective_hand_computed():
    loss, m = losses.policy_objective(LOGP, LOGP_OLD, ADV, KL, "clip", 0.2, 0.0)
    # min(ρA, clip(ρ)A): [min(1.5, 1.2), min(0.5, 0.8), min(-2.2, -2.2), min(-0.9, -0.9)]
    #                  = [1.2, 0.5, -2.2, -0.9] → mean -0.35 → loss 0.35
    np.testing.assert_allclose(loss, 0.35, rtol=1e-5)
    np.testing.assert_allclose(m["clip_fraction"], 0.5, rtol=1e-6)  # 1.5 and 0.5 are outside


def test_is_objective_hand_computed():
    loss, _ = losses.policy_objective(LOGP, LOGP_OLD, ADV, KL, "is", 0.2, 0.0)
    # ρA = [1.5, 0.5, -2.2, -0.9] → mean -0.275
    np.testing.assert_allclose(loss, 0.275, rtol=1e-5)


@pytest.mark.parametrize("objective", ["kl_fixed", "kl_adaptive"])
def test_kl_objective_hand_computed(objective):
    loss, _ = losses.policy_objective(LOGP, LOGP_OLD, ADV, KL, objective, 0.2, 3.0)
    # -mean(ρA) + β mean(KL) = 0.275 + 3 * 0.25
    np.testing.assert_allclose(loss, 0.275 + 0.75, rtol=1e-5)


def test_unknown_objective():
    with pytest.raises(ValueError, match="objective must be one of"):
        losses.policy_objective(LOGP, LOGP_OLD, ADV, KL, "trpo", 0.2, 0.0)


def test_clipping_removes_gradient_outside_the_trust_region():
    eps = 0.2

    def loss_of_logp(logp, adv):
        return losses.policy_objective(logp, jnp.zeros_like(logp), adv, jnp.zeros_like(logp), "clip", eps, 0.0)[0]

    ratios = jnp.array([0.5, 0.79, 0.81, 1.0, 1.19, 1.21, 2.0])
    for sign in (1.0, -1.0):
        adv = jnp.full(ratios.shape, sign)
        g = jax.grad(loss_of_logp)(jnp.log(ratios), adv)
        inside = (ratios > 1 - eps) & (ratios < 1 + eps)
        # With A > 0 the objective is flat above 1+ε, with A < 0 below 1-ε; the other side keeps
        # the (pessimistic) unclipped gradient.
        flat = ratios > 1 + eps if sign > 0 else ratios < 1 - eps
        assert np.all(np.asarray(g)[np.asarray(flat)] == 0.0)
        assert np.all(np.asarray(g)[np.asarray(~flat)] != 0.0)
        # Inside the region the gradient is the importance-sampling one: -ρA/N per sample.
        np.testing.assert_allclose(np.asarray(g)[inside], (-ratios * adv / len(ratios))[inside], rtol=1e-5)


def test_unclipped_objective_keeps_gradient_everywhere():
    g = jax.grad(lambda lp: losses.policy_objective(lp, jnp.zeros(3), jnp.ones(3), jnp.zeros(3), "is", 0.2, 0.0)[0])(
        jnp.log(jnp.array([0.1, 1.0, 10.0]))
    )
    np.testing.assert_allclose(g, -jnp.array([0.1, 1.0, 10.0]) / 3, rtol=1e-5)


def test_value_loss_plain_and_clipped():
    v = jnp.array([2.0, 0.0])
    v_old = jnp.array([1.0, 0.0])
    ret = jnp.array([3.0, 1.0])
    # plain: 0.5 * mean([1, 1]) = 0.5
    np.testing.assert_allclose(losses.value_loss(v, v_old, ret, False, 0.2), 0.5)
    # clipped: V change 1.0 is clipped to 0.2 → (1.2 - 3)^2 = 3.24 > 1; second sample unchanged
    np.testing.assert_allclose(losses.value_loss(v, v_old, ret, True, 0.2), 0.5 * (3.24 + 1.0) / 2, rtol=1e-6)


def test_adaptive_beta_rule():
    beta = jnp.asarray(1.0)
    np.testing.assert_allclose(losses.adapt_kl_beta(beta, jnp.asarray(0.02), 0.01), 2.0)
    np.testing.assert_allclose(losses.adapt_kl_beta(beta, jnp.asarray(0.005), 0.01), 0.5)
    np.testing.assert_allclose(losses.adapt_kl_beta(beta, jnp.asarray(0.01), 0.01), 1.0)


def test_gaussian_kl_log_prob_entropy():
    loc_p, scale_p = jnp.array([0.0, 1.0]), jnp.array([1.0, 0.5])
    loc_q, scale_q = jnp.array([0.5, 1.0]), jnp.array([2.0, 0.5])
    # KL per dim: log(σq/σp) + (σp² + (μp-μq)²)/(2σq²) - 1/2 = log 2 + 1.25/8 - 0.5, and 0
    expected = np.log(2.0) + 1.25 / 8 - 0.5
    np.testing.assert_allclose(distributions.kl(loc_p, scale_p, loc_q, scale_q), expected, rtol=1e-6)
    np.testing.assert_allclose(distributions.kl(loc_p, scale_p, loc_p, scale_p), 0.0, atol=1e-7)
    x = jnp.array([1.0, 1.0])
    # log N(1; 0, 1) + log N(1; 1, 0.5) = (-0.5 - ½log2π) + (-log 0.5 - ½log2π)
    np.testing.assert_allclose(distributions.log_prob(x, loc_p, scale_p), -0.5 + np.log(2) - np.log(2 * np.pi), rtol=1e-6)
    np.testing.assert_allclose(distributions.entropy(scale_p), 1.0 + np.log(2 * np.pi) + np.log(0.5), rtol=1e-6)


def test_clip_kl_hand_computed_and_its_special_cases():
    """clip_kl = clipped surrogate + β KL; with β = 0 it is clip, with ε = ∞ kl_fixed, with both is:
    the same loss and the same gradient (what lets a sweep train them in one program)."""
    loss, _ = losses.policy_objective(LOGP, LOGP_OLD, ADV, KL, "clip_kl", 0.2, 3.0)
    np.testing.assert_allclose(loss, 0.35 + 0.75, rtol=1e-5)

    def grad(objective, eps, beta):
        f = lambda logp: losses.policy_objective(logp, LOGP_OLD, ADV, KL * jnp.exp(logp), objective, eps, beta)[0]
        return jax.value_and_grad(f)(LOGP)

    for objective, (eps, beta) in {"clip": (0.2, 1.7), "kl_fixed": (0.2, 1.7), "is": (0.2, 1.7)}.items():
        over = losses.AS_CLIP_KL[objective]
        want = grad(objective, eps, beta)
        got = grad("clip_kl", over.get("clip_eps", eps), over.get("kl_beta", beta))
        np.testing.assert_allclose(got[0], want[0], rtol=1e-6, err_msg=objective)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-6, atol=1e-7, err_msg=objective)
    # and the gradients of the special cases do differ: the equalities above are not vacuous
    assert not np.allclose(grad("clip", 0.2, 0.0)[1], grad("is", 0.2, 0.0)[1])
    assert not np.allclose(grad("kl_fixed", 0.2, 1.7)[1], grad("is", 0.2, 0.0)[1])
