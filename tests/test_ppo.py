import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rl_jax import normalization, ppo
from rl_jax.utils import batch_axes
from tests.conftest import SMALL_CONFIG


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _params_close(a, b, **tol):
    for x, y in zip(_leaves(a), _leaves(b)):
        np.testing.assert_allclose(x, y, **tol)


def test_same_seed_same_result(small_init, small_run, small_hp):
    runs = []
    for _ in range(2):
        s = small_init(jax.random.key(3), small_hp)
        s, m = small_run(s, small_hp)
        runs.append((s, m))
    for x, y in zip(_leaves(runs[0][0].learner), _leaves(runs[1][0].learner)):
        np.testing.assert_array_equal(x, y)
    other = small_run(small_init(jax.random.key(4), small_hp), small_hp)[0]
    # and another seed gives another result
    assert not all(np.array_equal(x, y) for x, y in zip(_leaves(other.learner.params), _leaves(runs[0][0].learner.params)))


def test_second_chunk_does_not_recompile(small_trainer, small_hp):
    run = jax.jit(lambda s, hp: small_trainer.run(s, hp, 1), donate_argnums=0)
    s = jax.jit(small_trainer.init)(jax.random.key(0), small_hp)
    s, _ = run(s, small_hp)
    s, _ = run(s, small_hp)
    s, m = run(s, small_hp)
    assert run._cache_size() == 1
    assert int(s.iteration) == 3 and int(s.env_steps) == 3 * SMALL_CONFIG.batch_size
    np.testing.assert_array_equal(np.asarray(m["env_steps"]), [3 * SMALL_CONFIG.batch_size])


def _stack(states):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)


def test_vmapped_seeds_equal_separate_runs(small_trainer, small_init, small_run, small_hp):
    keys = jax.random.split(jax.random.key(7), 3)
    # one compiled init per seed, stacked; only the run is vmapped (jit(vmap(init)) can deadlock
    # in XLA's CPU runtime: benchmarks/NOTES.md)
    states = _stack([small_init(k, small_hp) for k in keys])
    batched = jax.jit(jax.vmap(lambda s: small_trainer.run(s, small_hp, 2)))
    vs, vm = batched(states)
    for i in range(3):
        s, m = small_run(small_init(keys[i], small_hp), small_hp)
        _params_close(jax.tree_util.tree_map(lambda x: x[i], vs.learner.params), s.learner.params, rtol=2e-4, atol=2e-5)
        np.testing.assert_allclose(vm["policy_loss"][i], m["policy_loss"], rtol=1e-3, atol=1e-5)


def test_vmapped_hyperparameters_equal_separate_runs(small_trainer, small_init, small_run, small_hp):
    lrs = jnp.array([1e-4, 3e-3], jnp.float32)
    hps = small_hp.replace(learning_rate=lrs)
    key = jax.random.key(11)
    states = _stack([small_init(key, small_hp.replace(learning_rate=lr)) for lr in lrs])
    sweep = jax.jit(jax.vmap(lambda s, hp: small_trainer.run(s, hp, 2), in_axes=(0, batch_axes(hps))))
    vs, _ = sweep(states, hps)
    finals = []
    for i in range(2):
        hp = small_hp.replace(learning_rate=lrs[i])
        s, _ = small_run(small_init(key, hp), hp)
        finals.append(s)
        _params_close(jax.tree_util.tree_map(lambda x: x[i], vs.learner.params), s.learner.params, rtol=2e-4, atol=2e-5)
    # and the two learning rates really did different things
    assert not np.allclose(_leaves(finals[0].learner.params)[1], _leaves(finals[1].learner.params)[1])


def test_ratio_is_one_at_the_first_step_and_policy_moves(small_trainer, small_init, small_hp):
    """Without normalisation the first minibatch sees π = π_old exactly (the stored behaviour
    log-probabilities are right); after the epochs the policy has moved (KL > 0). With
    normalisation the statistics first absorb the batch, so the ratio is near 1, not exactly."""
    learner = small_trainer.learner
    cfg1 = dataclasses.replace(SMALL_CONFIG, num_epochs=1, num_minibatches=1, normalize_observations=False)
    cfg1n = dataclasses.replace(cfg1, normalize_observations=True)
    one_step = ppo.make_learner(cfg1, small_trainer.env.observation_size, small_trainer.env.action_size)
    s = small_init(jax.random.key(0), small_hp)
    # two iterations so that the normaliser has data and is non-trivial
    s, _ = jax.jit(lambda s: small_trainer.run(s, small_hp, 2))(s)
    assert float(s.learner.obs_stats.count) > 0

    def collect(state, key):
        def body(carry, k):
            env_state = carry
            a, ex = learner.act(state.learner, env_state.obs, k)
            ns = small_trainer.env.step(env_state, a)
            from rl_jax.types import Transition
            tr = Transition(env_state.obs, a, ns.reward, ns.info["final_obs"], ns.done * (1 - ns.info["truncation"]),
                            ns.info["truncation"], ex["log_prob"], ex["loc"], ex["scale"])
            return ns, tr
        _, batch = jax.lax.scan(body, state.env_state, jax.random.split(key, SMALL_CONFIG.rollout_length))
        return batch

    raw = s.replace(learner=s.learner.replace(obs_stats=normalization.init(small_trainer.env.observation_size)))
    batch = jax.jit(collect)(raw, jax.random.key(1))  # acted on raw observations
    _, m = jax.jit(one_step.update)(raw.learner, batch, small_hp, jax.random.key(2))
    np.testing.assert_allclose(m["ratio_mean"], 1.0, atol=1e-6)
    np.testing.assert_allclose(m["kl"], 0.0, atol=1e-7)
    # with normalisation, the update first folds the batch into the statistics it then trains on
    one_step_n = ppo.make_learner(cfg1n, small_trainer.env.observation_size, small_trainer.env.action_size)
    batch = jax.jit(collect)(s, jax.random.key(1))
    new, m = jax.jit(one_step_n.update)(s.learner, batch, small_hp, jax.random.key(2))
    assert float(new.obs_stats.count) == float(s.learner.obs_stats.count) + SMALL_CONFIG.batch_size
    assert abs(float(m["ratio_mean"]) - 1.0) < 0.05
    _, m = jax.jit(learner.update)(s.learner, batch, small_hp, jax.random.key(2))
    assert float(m["policy_kl"]) > 0


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match=r"num_minibatches \(3\) must divide the batch"):
        ppo.PPOConfig(num_envs=4, rollout_length=8, num_minibatches=3).validate()
    with pytest.raises(ValueError, match="objective must be one of"):
        ppo.PPOConfig(objective="trust").validate()
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        ppo.PPOConfig(num_envs=0).validate()
    with pytest.raises(ValueError, match="lr_schedule 'linear' needs schedule_iterations"):
        ppo.PPOConfig(lr_schedule="linear").validate()
    with pytest.raises(ValueError, match=r"gamma must be in \[0, 1\]"):
        ppo.PPOHyperparams(gamma=1.5).validate()
    with pytest.raises(ValueError, match="learning_rate must be > 0"):
        ppo.PPOHyperparams(learning_rate=-1.0).validate()


def test_obs_clip_bounds_what_the_policy_sees_and_the_exported_policy_agrees():
    """Normalised observations are clipped to ±obs_clip (10 by default, SB3's); inf leaves them
    unclipped, as brax's are. The learner's and the exported policy's actions agree either way,
    and an eps or clip that is no positive number is refused naming the field."""
    from rl_jax import export, normalization

    obs = jnp.array([[50.0, -0.5], [-80.0, 2.0]])
    stats = normalization.RunningStats(jnp.asarray(100.0), jnp.zeros(2), jnp.full((2,), 100.0))  # std 1
    actions = {}
    for clip in (10.0, float("inf")):
        cfg = ppo.PPOConfig(num_envs=2, rollout_length=4, num_minibatches=1, obs_clip=clip, kernel_init="lecun_uniform")
        learner = ppo.make_learner(cfg, observation_size=2, action_size=1)
        state = learner.init(jax.random.key(0), ppo.PPOHyperparams()).replace(obs_stats=stats)
        seen = jnp.clip(obs, -clip, clip)
        loc, _ = ppo.networks.ppo_policy(cfg, 1).apply(state.params["policy"], seen)
        actions[clip] = learner.mode(state, obs)
        np.testing.assert_allclose(actions[clip], jnp.clip(loc, -1.0, 1.0), rtol=1e-6)
        params = {"params": {"policy": state.params["policy"]},
                  "obs_stats": {"count": stats.count, "mean": stats.mean, "m2": stats.m2}}
        saved = export.config_from_dict("ppo", json.loads(json.dumps(dataclasses.asdict(cfg))))  # as a run folder keeps it
        assert saved.obs_clip == clip
        np.testing.assert_allclose(export.make_policy("ppo", saved, 1)(params, obs), actions[clip], rtol=1e-6)
    assert not np.allclose(actions[10.0], actions[float("inf")])  # the clip changed what the policy saw
    for field, bad in (("obs_clip", 0.0), ("obs_clip", -1.0), ("adam_eps", 0.0), ("adam_eps", float("inf"))):
        with pytest.raises(ValueError, match=f"ppo config: {field} must be"):
            ppo.PPOConfig(**{field: bad}).validate()


@pytest.mark.parametrize("distribution,segments", [("normal", 0), ("tanh_normal", 4)])
def test_behaviour_under_updated_statistics_starts_the_first_update_at_a_ratio_of_one(distribution, segments):
    """Under LeCun-uniform init the first batch's move of the observation statistics moves the
    policy far from the one that collected it. ``behaviour_stats="updated"`` takes the behaviour
    policy under the updated statistics: at a learning rate of 1e-12 the update's KL is then 0
    and its ratio 1, and ``stats_kl`` reports what the statistics moved, the KL that
    ``"collected"`` (the default, which reports no ``stats_kl``) starts its update at. (With
    tanh_normal's state-dependent scale the KL's two directions differ; with segments, GAE is
    recomputed in every minibatch.)"""
    from rl_jax.types import Transition

    T, B = 8, 16
    hp = ppo.PPOHyperparams(learning_rate=1e-12)
    metrics = {}
    for behaviour in ("collected", "updated"):
        cfg = ppo.PPOConfig(num_envs=B, rollout_length=T, num_epochs=2, num_minibatches=4,
                            kernel_init="lecun_uniform", behaviour_stats=behaviour, policy_distribution=distribution,
                            gae_segment_length=segments, recompute_advantages=bool(segments))
        learner = ppo.make_learner(cfg, observation_size=3, action_size=2)
        state = learner.init(jax.random.key(0), hp)
        obs = 5.0 + 3.0 * jax.random.normal(jax.random.key(1), (T, B, 3))  # far from the unseen statistics' 0 and 1
        action, extras = jax.vmap(lambda o, k: learner.act(state, o, k))(obs, jax.random.split(jax.random.key(2), T))
        zeros = jnp.zeros((T, B))
        batch = Transition(obs, action, zeros, obs, zeros, zeros, **extras)
        _, metrics[behaviour] = jax.jit(learner.update)(state, batch, hp, jax.random.key(3))
    assert float(metrics["collected"]["kl"]) > 0.05 and "stats_kl" not in metrics["collected"]
    np.testing.assert_allclose(metrics["updated"]["kl"], 0.0, atol=1e-6)
    np.testing.assert_allclose(metrics["updated"]["ratio_mean"], 1.0, atol=1e-5)
    np.testing.assert_allclose(metrics["updated"]["stats_kl"], metrics["collected"]["kl"], rtol=1e-3)
    with pytest.raises(ValueError, match=r"behaviour_stats must be one of \['collected', 'updated'\]"):
        ppo.PPOConfig(behaviour_stats="new").validate()


def test_learning_rate_schedule_anneals(small_trainer):
    cfg = dataclasses.replace(SMALL_CONFIG, lr_schedule="linear", schedule_iterations=2)
    mult = ppo._lr_multiplier(cfg)
    total = 2 * cfg.num_epochs * cfg.num_minibatches
    np.testing.assert_allclose([mult(0), mult(total // 2), mult(total)], [1.0, 0.5, 0.0], atol=1e-6)


@pytest.mark.optimized
def test_ppo_solves_cartpole():
    """Learning test: the README's main job (quick preset) balances the pole.

    Balancing for the whole 500-step episode scores 500; a random policy scores about 20.
    With this seed the policy first reaches 500 near 160k steps; the threshold leaves margin.
    On the native backend (what ``auto`` picks on CPU; MJX is covered by tests/test_native.py
    and the env contract tests, and passed this test before the native backend existed).
    """
    import rl_jax

    summary = rl_jax.train(algo="ppo", env="cartpole", preset="quick", seed=0, num_timesteps=300_000,
                           progress=False, backend="native")
    assert summary["env_steps"] == 299_008  # 146 iterations × 2048: never more than asked
    assert summary["eval_return_mean"] >= 400.0, summary


def test_one_pass_bootstrap_values_equal_direct_evaluation():
    """V(s'_t) from the shifted value pass equals V evaluated on next_obs wherever GAE uses it
    (everywhere but at terminations, where it is multiplied by zero)."""
    rng = np.random.default_rng(0)
    T, B, D = 6, 4, 3
    w = jnp.asarray(rng.normal(size=(D,)), jnp.float32)
    value_fn = lambda o: jnp.tanh(o @ w)
    obs = jnp.asarray(rng.normal(size=(T, B, D)), jnp.float32)
    next_obs = jnp.concatenate([obs[1:], jnp.asarray(rng.normal(size=(1, B, D)), jnp.float32)])
    truncation = np.zeros((T, B), np.float32)
    termination = np.zeros((T, B), np.float32)
    truncation[1, 2] = truncation[4, 0] = 1.0
    termination[3, 1] = 1.0
    # after a truncation or termination, next_obs is the pre-reset observation, not obs[t+1]
    reset_rows = jnp.asarray(rng.normal(size=(T, B, D)), jnp.float32)
    ended = jnp.asarray((truncation + termination) > 0)[..., None]
    next_obs = jnp.where(ended, reset_rows, next_obs)
    values, boot = ppo._values_and_bootstraps(value_fn, obs, next_obs, jnp.asarray(truncation))
    np.testing.assert_allclose(values, value_fn(obs), rtol=1e-6)
    used = termination == 0
    np.testing.assert_allclose(np.asarray(boot)[used], np.asarray(value_fn(next_obs))[used], rtol=1e-6)


# ------------------------------------------------------------------- tanh-squashed policy


def test_tanh_entropy_estimate_matches_numerical_integration():
    """H[tanh U] for U ~ N(0.7, 0.8²) by quadrature over u against the mean of the one-sample
    estimate the loss uses; the stable log-Jacobian equals log(1 - tanh²) and stays finite."""
    from rl_jax import distributions

    loc, scale = jnp.array([0.7]), jnp.array([0.8])
    u = np.linspace(0.7 - 8 * 0.8, 0.7 + 8 * 0.8, 200_001)
    log_n = -0.5 * ((u - 0.7) / 0.8) ** 2 - np.log(0.8) - 0.5 * np.log(2 * np.pi)
    log_p_a = log_n - np.log1p(-np.tanh(u) ** 2)  # density of a = tanh(u), at a
    exact = -np.trapezoid(np.exp(log_n) * log_p_a, u)
    est = jax.vmap(lambda k: distributions.tanh_entropy(k, loc, scale))(jax.random.split(jax.random.key(0), 100_000))
    assert float(jnp.mean(est)) == pytest.approx(exact, abs=0.01)
    assert exact < float(distributions.entropy(scale)) - 0.1  # the squash lowers the entropy
    v = jnp.array([[-2.0, 0.0, 1.5]])
    np.testing.assert_allclose(distributions.tanh_log_det(v), np.sum(np.log1p(-np.tanh(v) ** 2)), rtol=1e-5)
    assert np.isfinite(float(distributions.tanh_log_det(jnp.array([30.0]))))


class _ActionEcho:
    """probe_env's point with the action the env received as the second observation."""

    def __init__(self):
        from tests import probe_env

        self.inner = probe_env.make(episode_length=10)
        self.observation_size, self.action_size, self.episode_length = 2, 1, 10

    def reset(self, key):
        return self.inner.reset(key)

    def step(self, state, action):
        s = self.inner.step(state, action)
        return s.replace(obs=jnp.stack([s.obs[0], action[0]]))


def test_tanh_normal_policy_squashes_actions_and_its_ratio_is_exact():
    """policy_distribution="tanh_normal" (brax's policy): the trainer steps the env with tanh of
    the stored Gaussian sample (the env echoes what it received: all inside (-1, 1), which an
    unsquashed sample of scale ~0.7 would leave), the first minibatch's ratio is 1 and KL 0 (the
    stored sample and its log-probability agree), and the greedy action and the exported policy
    are tanh of the mean."""
    from rl_jax import export
    from rl_jax.types import Transition

    cfg = ppo.PPOConfig(num_envs=64, rollout_length=8, num_epochs=1, num_minibatches=1, policy_hidden=(16,),
                        value_hidden=(16,), policy_distribution="tanh_normal", normalize_observations=False)
    hp = ppo.PPOHyperparams(learning_rate=1e-3)
    trainer = ppo.make_trainer(_ActionEcho(), cfg)
    s = jax.jit(trainer.init)(jax.random.key(0), hp)
    s, m = jax.jit(trainer.iteration)(s, hp)
    received = np.asarray(s.env_state.obs[:, 1])
    assert np.all(np.abs(received) < 1.0) and np.std(received) > 0.2
    assert np.isfinite(float(m["entropy"]))
    learner = trainer.learner

    def collect(state, key):
        def body(env_state, k):
            a, ex = learner.act(state.learner, env_state.obs, k)
            ns = trainer.env.step(env_state, learner.env_action(a))
            tr = Transition(env_state.obs, a, ns.reward, ns.info["final_obs"], ns.done * (1 - ns.info["truncation"]),
                            ns.info["truncation"], **ex)
            return ns, tr
        return jax.lax.scan(body, state.env_state, jax.random.split(key, cfg.rollout_length))[1]

    batch = jax.jit(collect)(s, jax.random.key(1))
    assert float(jnp.max(jnp.abs(batch.action))) > 1.0  # the stored sample is the unsquashed one
    _, m = jax.jit(learner.update)(s.learner, batch, hp, jax.random.key(2))
    np.testing.assert_allclose(m["ratio_mean"], 1.0, atol=1e-6)
    np.testing.assert_allclose(m["kl"], 0.0, atol=1e-7)
    obs = s.env_state.obs
    loc, _ = ppo.networks.ppo_policy(cfg, 1).apply(s.learner.params["policy"], obs)
    np.testing.assert_allclose(trainer.mode(s, obs), jnp.tanh(loc), rtol=1e-6)
    policy = export.make_policy("ppo", cfg, 1)
    np.testing.assert_allclose(policy(trainer.policy_params(s), obs), jnp.tanh(loc), rtol=1e-6)
    with pytest.raises(ValueError, match=r"policy_distribution must be one of \['normal', 'tanh_normal'\]"):
        ppo.PPOConfig(policy_distribution="beta").validate()


@pytest.mark.optimized
def test_tanh_normal_ppo_solves_cartpole():
    """Learning test for the squashed policy: the quick preset with brax's policy distribution.
    It learns slower than the Gaussian at this preset (179 at 300k steps against ≥ 400); seeds
    0 and 1 scored 484 and 500 at 600k steps and 500 at 1M, so 600k steps and 400 leave margin."""
    import rl_jax

    summary = rl_jax.train(algo="ppo", env="cartpole", preset="quick", seed=0, num_timesteps=600_000,
                           progress=False, backend="native", overrides={"policy_distribution": "tanh_normal"})
    assert summary["eval_return_mean"] >= 400.0, summary


# ------------------------------------------------------- GAE segments, per-minibatch GAE


def test_segment_cuts_make_gae_of_each_segment_separately():
    """gae_segment_length: GAE over the cut rollout equals GAE of each segment on its own, each
    bootstrapped from V of the state after it; episode ends inside a segment still count."""
    from rl_jax.returns import gae

    rng = np.random.default_rng(0)
    T, B, L = 12, 3, 4
    r, v, v_next = (jnp.asarray(rng.normal(size=(T, B)), jnp.float32) for _ in range(3))
    term = jnp.asarray(rng.random((T, B)) < 0.1, jnp.float32)
    done = jnp.maximum(term, jnp.asarray(rng.random((T, B)) < 0.1, jnp.float32))
    adv, ret = gae(r, v, v_next, term, ppo.segment_cuts(done, L), 0.97, 0.95)
    for k in range(0, T, L):
        a_k, r_k = gae(r[k:k + L], v[k:k + L], v_next[k:k + L], term[k:k + L], done[k:k + L], 0.97, 0.95)
        np.testing.assert_allclose(adv[k:k + L], a_k, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(ret[k:k + L], r_k, rtol=1e-5, atol=1e-6)
    whole, _ = gae(r, v, v_next, term, done, 0.97, 0.95)
    assert not np.allclose(adv, whole)  # the cuts change the estimate
    np.testing.assert_array_equal(ppo.segment_cuts(done, T), jnp.maximum(done, jnp.zeros_like(done).at[-1].set(1)))


def _walk_batch(T, B, D, A, seed=0, truncations=((1, 0), (6, 2))):
    """A time-contiguous synthetic batch: next_obs[t] = obs[t + 1] except where an episode ended
    (terminations at random, truncations at the given (t, env) cells, inside segments of 4)."""
    from rl_jax.types import Transition

    rng = np.random.default_rng(seed)
    obs = np.cumsum(rng.normal(size=(T + 1, B, D)), axis=0).astype(np.float32)
    term = (rng.random((T, B)) < 0.05).astype(np.float32)
    trunc = np.zeros((T, B), np.float32)
    for t, e in truncations:
        trunc[t, e], term[t, e] = 1.0, 0.0
    next_obs = obs[1:].copy()
    ended = (term + trunc) > 0
    next_obs[ended] = rng.normal(size=(int(ended.sum()), D))  # the pre-reset observation
    loc = rng.normal(size=(T, B, A)).astype(np.float32) * 0.1
    scale = np.full((T, B, A), 0.8, np.float32)
    action = (loc + scale * rng.normal(size=(T, B, A))).astype(np.float32)
    logp = ppo.distributions.log_prob(jnp.asarray(action), jnp.asarray(loc), jnp.asarray(scale))
    return Transition(jnp.asarray(obs[:-1]), jnp.asarray(action), jnp.asarray(rng.normal(size=(T, B)), jnp.float32),
                      jnp.asarray(next_obs), jnp.asarray(term), jnp.asarray(trunc), logp, jnp.asarray(loc),
                      jnp.asarray(scale))


def test_recomputed_advantages_equal_the_fixed_ones_before_the_first_step():
    """recompute_advantages (brax's scheme): with one minibatch and one epoch the only GAE is
    computed before any step, so the update equals the fixed-GAE one (same segments); with more
    steps the value network has moved between minibatches and the results differ."""
    T, B, D, A = 8, 6, 3, 2
    batch = _walk_batch(T, B, D, A)
    hp = ppo.PPOHyperparams(learning_rate=1e-2, gamma=0.97)
    base = ppo.PPOConfig(num_envs=B, rollout_length=T, num_epochs=1, num_minibatches=1, policy_hidden=(8,),
                         value_hidden=(8,), gae_segment_length=4)
    results = {}
    for epochs in (1, 3):
        for rec in (False, True):
            cfg = dataclasses.replace(base, num_epochs=epochs, num_minibatches=epochs, recompute_advantages=rec)
            learner = ppo.make_learner(cfg, D, A)
            s0 = learner.init(jax.random.key(0), hp)
            results[epochs, rec] = jax.jit(learner.update)(s0, batch, hp, jax.random.key(1))
    (one_fixed, m_fixed), (one_rec, m_rec) = results[1, False], results[1, True]
    _params_close(one_fixed.params, one_rec.params, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m_fixed["loss"], m_rec["loss"], rtol=1e-5)
    np.testing.assert_allclose(m_fixed["value_loss"], m_rec["value_loss"], rtol=1e-5)
    # three epochs of three minibatches each: V moves, so the recomputed targets differ
    v_fixed = jax.tree_util.tree_leaves(results[3, False][0].params["value"])
    v_rec = jax.tree_util.tree_leaves(results[3, True][0].params["value"])
    assert max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(v_fixed, v_rec)) > 1e-4


def test_recomputed_advantages_come_from_the_value_network_after_the_previous_step():
    """The second of two whole-batch steps with recompute_advantages equals one fixed-GAE step
    taken from the state after the first: its GAE comes from the updated V. (No truncations
    here: at truncated steps V(s'_t) keeps its pre-update value, which the fixed step would not.)"""
    T, B, D, A = 8, 6, 3, 2
    batch = _walk_batch(T, B, D, A, truncations=())
    hp = ppo.PPOHyperparams(learning_rate=3e-2, gamma=0.97)
    cfg = ppo.PPOConfig(num_envs=B, rollout_length=T, num_epochs=1, num_minibatches=1, policy_hidden=(8,),
                        value_hidden=(8,), gae_segment_length=4, normalize_observations=False)
    one_fixed = ppo.make_learner(cfg, D, A)
    two_rec = ppo.make_learner(dataclasses.replace(cfg, num_epochs=2, recompute_advantages=True), D, A)
    s0 = one_fixed.init(jax.random.key(0), hp)
    s1, _ = jax.jit(one_fixed.update)(s0, batch, hp, jax.random.key(1))
    expected, _ = jax.jit(one_fixed.update)(s1, batch, hp, jax.random.key(2))
    got, _ = jax.jit(two_rec.update)(s0, batch, hp, jax.random.key(3))
    _params_close(got.params, expected.params, rtol=1e-4, atol=1e-5)
    # and not what the step from stale advantages gives: two fixed-GAE steps
    stale, _ = jax.jit(ppo.make_learner(dataclasses.replace(cfg, num_epochs=2), D, A).update)(
        s0, batch, hp, jax.random.key(3))
    diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in
               zip(jax.tree_util.tree_leaves(stale.params), jax.tree_util.tree_leaves(expected.params)))
    assert diff > 1e-4


def test_a_batch_longer_than_one_rollout_is_not_cut_in_the_middle():
    """With gae_segment_length=0 the learner's GAE runs over the batch's whole time axis, also
    for a batch of 2 × rollout_length steps of half the envs (a user's own data)."""
    from rl_jax.returns import gae

    cfg = ppo.PPOConfig(num_envs=4, rollout_length=4, num_epochs=1, num_minibatches=1, policy_hidden=(8,),
                        value_hidden=(8,), normalize_observations=False, kernel_init="lecun_uniform")
    learner = ppo.make_learner(cfg, 3, 2)
    hp = ppo.PPOHyperparams(gamma=0.97, gae_lambda=1.0)
    batch = _walk_batch(8, 2, 3, 2, truncations=())
    batch = batch.replace(termination=jnp.zeros_like(batch.termination))  # one episode per env
    s0 = learner.init(jax.random.key(0), hp)
    _, m = jax.jit(learner.update)(s0, batch, hp, jax.random.key(1))
    v = lambda o: ppo.networks.ValueNet((8,), "tanh", "lecun_uniform").apply(s0.params["value"], o)
    values, next_values = v(batch.obs), v(batch.next_obs)
    adv, _ = gae(batch.reward * hp.reward_scale, values, next_values, batch.termination, batch.done, 0.97, 1.0)
    np.testing.assert_allclose(m["advantage_mean"], jnp.mean(adv), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match=r"batch has 4 time steps, not a multiple of gae_segment_length \(3\)"):
        seg = ppo.make_learner(dataclasses.replace(cfg, rollout_length=6, num_envs=2, gae_segment_length=3), 3, 2)
        seg.update(seg.init(jax.random.key(0), hp), _walk_batch(4, 3, 3, 2, truncations=()), hp,
                   jax.random.key(1))


def test_segment_config_errors_name_the_field():
    with pytest.raises(ValueError, match=r"gae_segment_length \(3\) must divide rollout_length \(8\)"):
        ppo.PPOConfig(num_envs=4, rollout_length=8, num_minibatches=4, gae_segment_length=3).validate()
    with pytest.raises(ValueError, match=r"num_minibatches \(16\) must divide the number of segments .* = 8"):
        ppo.PPOConfig(num_envs=4, rollout_length=8, num_minibatches=16, gae_segment_length=4,
                      recompute_advantages=True).validate()
    with pytest.raises(ValueError, match="gae_segment_length must be an integer >= 0"):
        ppo.PPOConfig(gae_segment_length=-1).validate()


def _layers(params):
    """Each Dense layer's (kernel, bias) of one network's parameters."""
    leaves = {jax.tree_util.keystr(p): x for p, x in jax.tree_util.tree_leaves_with_path(params)}
    return [(k, leaves[path.replace("kernel", "bias")]) for path, k in leaves.items() if "kernel" in path]


@pytest.mark.parametrize("init, kernel_var, bias_var", [
    ("lecun_uniform", 1.0, 0.0),  # brax's networks
    ("torch", 1.0 / 3.0, 1.0 / 3.0),  # PyTorch's nn.Linear, which SB3 keeps when ortho_init is off
])
def test_uniform_inits_hold_in_every_layer(init, kernel_var, bias_var):
    """kernel_init="lecun_uniform": every kernel, the heads included, is uniform within
    ±√(3 / fan_in) with the variance 1 / fan_in, biases zero; "torch": kernels and biases
    uniform within ±1 / √fan_in (variance 1 / (3 fan_in)); the default keeps the orthogonal
    init with a 0.01-gain policy head."""
    for dist in ("normal", "tanh_normal"):
        cfg = ppo.PPOConfig(policy_hidden=(256, 256), value_hidden=(256,), policy_distribution=dist,
                            kernel_init=init)
        learner = ppo.make_learner(cfg, 64, 3)
        params = learner.init(jax.random.key(0), ppo.PPOHyperparams()).params
        for net in ("policy", "value"):
            layers = _layers(params[net])
            assert len(layers) == (3 if net == "policy" else 2)
            for k, b in layers:
                fan_in = k.shape[0]
                bound = np.sqrt(3.0 * kernel_var / fan_in)
                assert float(jnp.max(jnp.abs(k))) <= bound + 1e-6
                np.testing.assert_allclose(float(jnp.var(k)), kernel_var / fan_in, rtol=0.15)
                assert float(jnp.max(jnp.abs(b))) <= np.sqrt(3.0 * bias_var / fan_in) + 1e-6
                assert (float(jnp.max(jnp.abs(b))) > 0) == (bias_var > 0)
                if b.size >= 64 and bias_var:
                    np.testing.assert_allclose(float(jnp.var(b)), bias_var / fan_in, rtol=0.3)
    default = ppo.make_learner(ppo.PPOConfig(policy_hidden=(256, 256)), 64, 3)
    head = default.init(jax.random.key(0), ppo.PPOHyperparams()).params["policy"]["params"]["MLP_0"]["Dense_2"]["kernel"]
    assert float(jnp.max(jnp.abs(head))) < 0.02  # orthogonal with gain 0.01
    with pytest.raises(ValueError, match=r"kernel_init must be one of \['orthogonal', 'lecun_uniform', 'torch'\]"):
        ppo.PPOConfig(kernel_init="xavier").validate()


def test_active_epochs_and_clip_kl_train_as_their_own_programs():
    """One update program with num_epochs = 3 and objective clip_kl, vmapped over runs whose
    active_epochs, (ε, β) and adapt_kl_beta differ, gives each run the update of its own program (num_epochs =
    active_epochs, its own objective): what a fused sweep relies on."""
    from rl_jax import losses

    T, B, D, A = 8, 4, 3, 2
    batch = _walk_batch(T, B, D, A)
    base = ppo.PPOConfig(num_envs=B, rollout_length=T, num_epochs=3, num_minibatches=2, policy_hidden=(8,),
                         value_hidden=(8,), objective="clip_kl")
    hp = ppo.PPOHyperparams(learning_rate=3e-2, clip_eps=0.1, kl_beta=0.5)
    fused = ppo.make_learner(base, D, A)
    s0 = fused.init(jax.random.key(0), hp)
    cases = [("is", 1), ("clip", 3), ("kl_fixed", 2), ("kl_adaptive", 2)]
    hps = [hp.replace(active_epochs=float(e), adapt_kl_beta=0.0).replace(**losses.AS_CLIP_KL[o]) for o, e in cases]
    stack = lambda *xs: jnp.stack([jnp.asarray(x, jnp.float32) for x in xs])
    stacked = jax.tree_util.tree_map(stack, *hps)
    # each run starts from its own hyperparameters, as a sweep's runs do (the state's β comes from them)
    states = jax.tree_util.tree_map(stack, *[fused.init(jax.random.key(0), h) for h in hps])
    key = jax.random.key(1)
    got, got_m = jax.jit(jax.vmap(lambda s, h: fused.update(s, batch, h, key)))(states, stacked)
    for i, (objective, epochs) in enumerate(cases):
        own = ppo.make_learner(dataclasses.replace(base, objective=objective, num_epochs=epochs), D, A)
        want, want_m = jax.jit(own.update)(s0, batch, hp, key)
        mine = jax.tree_util.tree_map(lambda x: x[i], got)
        _params_close(mine.params, want.params, rtol=1e-4, atol=1e-6)
        for k in ("loss", "value_loss", "policy_kl", "entropy", "grad_norm"):
            np.testing.assert_allclose(got_m[k][i], want_m[k], rtol=1e-4, atol=1e-6, err_msg=f"{objective} {k}")
        if objective.startswith("kl_"):  # (β is 0 in the fused is and clip runs, which have no KL term)
            # β for the next update: adapted for kl_adaptive, kept for kl_fixed
            np.testing.assert_allclose(got_m["kl_beta"][i], want_m["kl_beta"], rtol=1e-6, err_msg=objective)
            np.testing.assert_allclose(mine.kl_beta, want.kl_beta, rtol=1e-6, err_msg=objective)
    assert float(got.kl_beta[3]) != 0.5 and float(got.kl_beta[2]) == 0.5  # kl_adaptive's β moved, kl_fixed's not
    # unvmapped, the skipped epochs are a real cond: active_epochs = 1 is one epoch's update
    one, _ = jax.jit(fused.update)(fused.init(jax.random.key(0), hps[0]), batch, hps[0], key)
    _params_close(one.params, jax.tree_util.tree_map(lambda x: x[0], got).params, rtol=1e-4, atol=1e-6)
    # the runs differ from each other (the comparison above is not vacuous)
    leaves = jax.tree_util.tree_leaves(got.params)
    for i, j in ((0, 1), (1, 2), (0, 2)):
        assert max(float(jnp.max(jnp.abs(x[i] - x[j]))) for x in leaves) > 1e-4


def test_active_epochs_is_checked_against_num_epochs():
    cfg = ppo.PPOConfig(num_envs=4, rollout_length=8, num_epochs=2, num_minibatches=2, policy_hidden=(8,),
                        value_hidden=(8,))
    with pytest.raises(ValueError, match=r"active_epochs must be a whole number >= 1"):
        ppo.PPOHyperparams(active_epochs=0.5).validate()
    with pytest.raises(ValueError, match=r"active_epochs must be at most num_epochs \(2\)"):
        ppo.check_active_epochs(cfg, ppo.PPOHyperparams(active_epochs=3))
    ppo.check_active_epochs(cfg, ppo.PPOHyperparams(active_epochs=2))
    ppo.PPOHyperparams(clip_eps=float("inf")).validate()  # inf: no clipping
    with pytest.raises(ValueError, match="clip_eps must be > 0"):
        ppo.PPOHyperparams(clip_eps=0.0).validate()
    with pytest.raises(ValueError, match=r"adapt_kl_beta must be 0 or 1"):
        ppo.PPOHyperparams(adapt_kl_beta=0.5).validate()
    ppo.PPOHyperparams(adapt_kl_beta=1.0).validate()


def test_normalized_rewards_make_the_update_blind_to_the_reward_scale(cartpole_env, small_hp):
    """With normalize_rewards, multiplying every reward by 100 leaves training unchanged (up to
    float rounding): the learner sees rewards in units of the discounted return's spread."""
    trainer = ppo.make_trainer(cartpole_env, dataclasses.replace(SMALL_CONFIG, normalize_rewards=True))
    run = jax.jit(lambda s, hp: trainer.run(s, hp, 3))
    init = jax.jit(trainer.init)
    a, ma = run(init(jax.random.key(0), small_hp), small_hp)
    big = small_hp.replace(reward_scale=jnp.float32(100.0))
    b, mb = run(init(jax.random.key(0), big), big)
    _params_close(a.learner.params, b.learner.params, rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(mb["return_std"], 100 * ma["return_std"], rtol=1e-4)
    # the trace holds one return per env, the stats count every step
    assert a.learner.return_stats.trace.shape == (SMALL_CONFIG.num_envs,)
    assert int(a.learner.return_stats.stats.count) == 3 * SMALL_CONFIG.batch_size


def test_normalize_rewards_needs_the_batch_to_keep_its_envs(small_hp):
    cfg = ppo.PPOConfig(num_envs=6, rollout_length=8, num_epochs=1, num_minibatches=2, policy_hidden=(8,),
                        value_hidden=(8,), normalize_rewards=True)
    learner = ppo.make_learner(cfg, 3, 2)
    state = learner.init(jax.random.key(0), small_hp)
    learner.update(state, _walk_batch(8, 6, 3, 2), small_hp, jax.random.key(1))  # [T, num_envs]: fine
    with pytest.raises(ValueError, match="normalize_rewards: the batch has 3 envs, config.num_envs is 6"):
        learner.update(state, _walk_batch(16, 3, 3, 2, truncations=()), small_hp, jax.random.key(1))


def test_target_kl_stops_the_update_once_a_minibatch_drifts_too_far():
    """``target_kl``: a minibatch whose KL(π_old || π) before its step exceeds 1.5 × target_kl
    takes no step, and nor does any after it in the update. inf is the unchecked update, bit
    for bit; a tiny target lets only the first step run (its KL is that of the collecting
    policy, 0); vmapped over runs, each stops as it would alone."""
    T, B, D, A = 8, 4, 3, 2
    config = ppo.PPOConfig(num_envs=B, rollout_length=T, num_epochs=3, num_minibatches=2, policy_hidden=(8,),
                           value_hidden=(8,), normalize_observations=False)
    hp = ppo.PPOHyperparams(learning_rate=3e-2)
    learner = ppo.make_learner(config, D, A)
    s0 = learner.init(jax.random.key(0), hp)
    batch = _walk_batch(T, B, D, A)
    # the batch as the initial policy collected it, so that the first minibatch's KL is 0
    action, extras = learner.act(s0, batch.obs.reshape(T * B, D), jax.random.key(5))
    batch = batch.replace(action=action.reshape(T, B, A),
                          **{k: v.reshape(T, B, *v.shape[1:]) for k, v in extras.items()})
    key = jax.random.key(1)
    update = jax.jit(learner.update)
    unchecked, m_none = update(s0, batch, hp, key)
    never, m_inf = update(s0, batch, hp.replace(target_kl=float("inf")), key)
    for x, y in zip(_leaves(unchecked.params), _leaves(never.params)):
        np.testing.assert_array_equal(x, y)
    assert "steps_taken" not in m_none and float(m_inf["steps_taken"]) == 1.0
    tiny = hp.replace(target_kl=1e-5)
    first, m_tiny = update(s0, batch, tiny, key)
    assert float(m_tiny["steps_taken"]) == pytest.approx(1 / 6)  # one of 3 epochs × 2 minibatches

    def counts(state):  # Adam's steps taken, and the learning-rate schedule's slots passed
        import optax
        nodes = jax.tree_util.tree_leaves(state.opt_state, is_leaf=lambda x: isinstance(
            x, (optax.ScaleByAdamState, optax.ScaleByScheduleState)))
        return tuple(int(n.count) for n in nodes if isinstance(n, (optax.ScaleByAdamState, optax.ScaleByScheduleState)))

    # the stopping step and those after it leave Adam as it was; the schedule moves on, so a
    # decaying learning rate still ends where it was planned to
    assert counts(first) == (1, 6) and counts(unchecked) == (6, 6)
    moved = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(_leaves(first.params), _leaves(s0.params)))
    assert moved > 1e-4  # the first step ran
    assert 0 < float(m_tiny["policy_kl"]) < float(m_none["policy_kl"])
    runs = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]),
                                  hp.replace(target_kl=float("inf")), tiny)
    both, m_both = jax.jit(jax.vmap(lambda h: learner.update(s0, batch, h, key)))(runs)
    _params_close(jax.tree_util.tree_map(lambda x: x[0], both.params), never.params, rtol=1e-5, atol=1e-6)
    _params_close(jax.tree_util.tree_map(lambda x: x[1], both.params), first.params, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m_both["steps_taken"], [1.0, 1 / 6], rtol=1e-6)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match=r"target_kl must be > 0 \(inf: never stop; or None: no check\)"):
            ppo.PPOHyperparams(target_kl=bad).validate()
    ppo.PPOHyperparams(target_kl=float("inf")).validate()
