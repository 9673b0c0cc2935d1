import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rl_jax import losses, sac
from rl_jax.replay import Experience
from rl_jax.utils import as_float_arrays

from tests.conftest import SMALL_SAC_CONFIG as SMALL, SMALL_SAC_HP as HP  # noqa: F401 (the small_sac fixture's)


def test_critic_target_hand_computed():
    # Three transitions: ordinary, truncated (keeps the bootstrap), terminal (cuts it).
    r = jnp.array([1.0, 1.0, 1.0])
    termination = jnp.array([0.0, 0.0, 1.0])
    next_q = jnp.array([[2.0, 3.0], [2.0, 3.0], [2.0, 3.0]])  # min is 2
    next_logp = jnp.array([-1.0, -1.0, -1.0])
    y = losses.sac_critic_target(r, termination, next_q, next_logp, 0.9, 0.5)
    # ordinary/truncated: 1 + 0.9 * (2 - 0.5 * (-1)) = 1 + 0.9 * 2.5 = 3.25; terminal: 1
    np.testing.assert_allclose(y, [3.25, 3.25, 1.0], rtol=1e-6)


def test_critic_loss_sums_the_twin_critics():
    q = jnp.array([[1.0, 2.0], [3.0, 3.0]])
    y = jnp.array([2.0, 3.0])
    # critic 1: 0.5 * mean([1, 0]) = 0.25; critic 2: 0.5 * mean([0, 0]) = 0
    np.testing.assert_allclose(losses.sac_critic_loss(q, y), 0.25)


def test_actor_and_temperature_loss_signs():
    # The actor loss falls as min Q rises and as the policy's log-probability falls (more entropy).
    q_pi = jnp.array([[1.0, 2.0]])
    g_q = jax.grad(lambda q: losses.sac_actor_loss(q, jnp.array([0.0]), 0.2))(q_pi)
    np.testing.assert_allclose(g_q, [[-1.0, 0.0]])  # only the smaller critic gets gradient
    g_logp = jax.grad(lambda lp: losses.sac_actor_loss(q_pi, lp, 0.2))(jnp.array([0.0]))
    np.testing.assert_allclose(g_logp, [0.2])
    # Entropy (−log π = 1) below the target (3): gradient descent must raise log α.
    g = jax.grad(losses.sac_alpha_loss)(jnp.array(0.0), jnp.array([-1.0]), 3.0)
    assert float(g) < 0
    # Entropy above the target: lower α.
    g = jax.grad(losses.sac_alpha_loss)(jnp.array(0.0), jnp.array([-5.0]), 3.0)
    assert float(g) > 0


def _random_batch(key, n, obs_size, act_size):
    ks = jax.random.split(key, 4)
    return Experience(
        obs=jax.random.normal(ks[0], (n, obs_size)), action=jax.random.uniform(ks[1], (n, act_size), minval=-1, maxval=1),
        reward=jax.random.normal(ks[2], (n,)), next_obs=jax.random.normal(ks[3], (n, obs_size)),
        termination=jnp.zeros((n,)), truncation=jnp.zeros((n,)),
    )


def test_polyak_update_and_learner_inside_user_jit():
    learner = sac.make_learner(SMALL, 3, 1)
    hp = as_float_arrays(HP)
    state = learner.init(jax.random.key(0), hp)
    batch = _random_batch(jax.random.key(1), 32, 3, 1)
    new, m = jax.jit(learner.update)(state, batch, hp, jax.random.key(2))
    expected = jax.tree_util.tree_map(lambda c, t: 0.1 * c + 0.9 * t, new.critic_params, state.target_critic_params)
    for a, b in zip(jax.tree_util.tree_leaves(new.target_critic_params), jax.tree_util.tree_leaves(expected)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    assert int(new.num_updates) == 1

    # A user's own jit + scan of many updates on one fixed batch of terminal transitions (so the
    # target is the reward itself): the critics fit it.
    batch = batch.replace(termination=jnp.ones_like(batch.termination))

    @jax.jit
    def fit(state, key):
        def body(s, k):
            return learner.update(s, batch, hp, k)
        return jax.lax.scan(body, state, jax.random.split(key, 200))

    _, metrics = fit(state, jax.random.key(3))
    assert float(metrics["critic_loss"][-20:].mean()) < 0.5 * float(metrics["critic_loss"][:5].mean())


def test_fixed_alpha_stays_fixed():
    cfg = dataclasses.replace(SMALL, learn_alpha=False)
    learner = sac.make_learner(cfg, 3, 1)
    hp = as_float_arrays(HP.replace(init_alpha=0.3))
    s = learner.init(jax.random.key(0), hp)
    s, m = learner.update(s, _random_batch(jax.random.key(1), 16, 3, 1), hp, jax.random.key(2))
    np.testing.assert_allclose(m["alpha"], 0.3, rtol=1e-6)


def test_determinism_and_no_recompile(small_sac):
    trainer, hp, init, run = small_sac
    a, ma = run(init(jax.random.key(5), hp), hp)
    a, ma = run(a, hp)
    b, mb = run(init(jax.random.key(5), hp), hp)
    b, mb = run(b, hp)
    assert run._cache_size() == 1
    for x, y in zip(jax.tree_util.tree_leaves(a.learner), jax.tree_util.tree_leaves(b.learner)):
        np.testing.assert_array_equal(x, y)
    # 6 iterations × 8 env steps: warm-up (16 steps) first, updates once 16 transitions are stored
    np.testing.assert_array_equal(ma["env_steps"], [32, 40, 48])
    assert int(a.learner.num_updates) == 2 * 5  # iterations 2..6 learn (replay size >= 16)
    assert int(a.replay.size) == 48 and int(a.replay.position) == 48


def test_buffer_too_large_is_refused_before_compiling():
    cfg = dataclasses.replace(SMALL, buffer_capacity=2**31 - 1)
    # pendulum transitions are 40 B: 2^31 of them need 80 GiB
    with pytest.raises(ValueError, match=r"replay buffer: capacity 2,147,483,647 needs 80.0 GiB .* use buffer_capacity <="):
        sac.make_trainer(envs.make("pendulum"), cfg)


@pytest.mark.optimized
def test_sac_solves_pendulum_with_fewer_env_steps_than_ppo():
    """The lecture's data-efficiency claim, checked: at 12k env steps (60 episodes) SAC swings
    the pendulum up and holds it (a good policy scores about -150 to -200, a random one about
    -1200), while PPO at the same number of env steps is still far from it. Both on the native
    backend (``auto`` on CPU)."""
    import rl_jax

    threshold = -400.0
    steps = 12_000
    s = rl_jax.train(algo="sac", env="pendulum", preset="quick", seed=0, num_timesteps=steps, progress=False,
                     backend="native")
    assert s["env_steps"] == steps
    assert s["eval_return_mean"] >= threshold, s
    p = rl_jax.train(algo="ppo", env="pendulum", preset="quick", seed=0, num_timesteps=steps, progress=False,
                     overrides={"gamma": 0.95, "gae_lambda": 0.9}, backend="native")
    assert p["eval_return_mean"] < threshold, p


def test_vmapped_seeds_equal_separate_runs(small_sac):
    trainer, hp, init, run = small_sac
    keys = jax.random.split(jax.random.key(9), 2)
    # one compiled init per seed, stacked; only the run is vmapped (jit(vmap(init)) can deadlock
    # in XLA's CPU runtime: benchmarks/NOTES.md)
    states = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[init(k, hp) for k in keys])
    batched = jax.jit(jax.vmap(lambda s: trainer.run(s, hp, 3)))
    vs, vm = batched(states)
    for i in range(2):
        s, m = run(init(keys[i], hp), hp)
        for a, b in zip(jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[i], vs.learner)),
                        jax.tree_util.tree_leaves(s.learner)):
            np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-5)
        np.testing.assert_allclose(vm["critic_loss"][i], m["critic_loss"], rtol=1e-3, atol=1e-5)


def test_update_gate_select_equals_cond(small_sac):
    """The warm-up gate as a select (GPU default) gives what the conditional (CPU default) gives:
    no update before learning starts, the same updates after it."""
    trainer, hp, init, run = small_sac
    a, ma = run(init(jax.random.key(3), hp), hp)
    a, ma2 = run(a, hp)
    sel = sac.make_trainer(envs.make("pendulum"), dataclasses.replace(SMALL, update_gate="select"))
    run_sel = jax.jit(lambda s, hp: sel.run(s, hp, 3))
    b, mb = run_sel(jax.jit(sel.init)(jax.random.key(3), hp), hp)
    b, mb2 = run_sel(b, hp)
    assert int(b.learner.num_updates) == int(a.learner.num_updates) == 2 * 5  # warm-up iteration skipped
    for x, y in zip(jax.tree_util.tree_leaves((a.learner, a.replay, a.env_state.obs)),
                    jax.tree_util.tree_leaves((b.learner, b.replay, b.env_state.obs))):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    for k in ("critic_loss", "actor_loss", "alpha"):
        np.testing.assert_allclose(np.r_[ma[k], ma2[k]], np.r_[mb[k], mb2[k]], rtol=1e-5, atol=1e-6)
    assert float(mb["critic_loss"][0]) == 0.0  # the skipped iteration reports zeros, not the discarded update's


def test_update_gate_is_validated():
    with pytest.raises(ValueError, match=r"update_gate must be one of \['auto', 'cond', 'select'\], got 'maybe'"):
        sac.make_trainer(envs.make("pendulum"), dataclasses.replace(SMALL, update_gate="maybe"))


def test_gated_is_a_conditional_on_cpu_and_a_select_elsewhere():
    from rl_jax.utils import gated

    def f(pred, x):
        return gated(pred, lambda y: y * 2.0, lambda y: y - 1.0, x)

    traced = jax.jit(f).trace(jnp.array(True), jnp.ones(3))
    cpu = traced.lower(lowering_platforms=("cpu",)).as_text()
    gpu = traced.lower(lowering_platforms=("cuda",)).as_text()
    assert "stablehlo.select" not in cpu and "stablehlo.case" in cpu
    assert "stablehlo.select" in gpu
    for pred, want in ((True, 2.0), (False, 0.0)):
        for select in (None, False, True):
            out = jax.jit(lambda p, x: gated(p, lambda y: y * 2.0, lambda y: y - 1.0, x, select=select))(
                jnp.array(pred), jnp.ones(3))
            np.testing.assert_array_equal(out, np.full(3, want))
    # under vmap (seeds of a sweep) the predicate is batched, and each lane takes its own branch
    out = jax.vmap(lambda p, x: gated(p, lambda y: y * 2.0, lambda y: y - 1.0, x))(jnp.array([True, False]), jnp.ones((2, 3)))
    np.testing.assert_array_equal(out, [[2.0] * 3, [0.0] * 3])


def test_warmup_actions_policy_acts_with_the_initial_policy(small_sac):
    """``warmup_actions="policy"`` (brax's prefill) fills the warm-up with the policy's own samples:
    the run is the one without any warm-up (same key, same learning start), and its warm-up actions
    are not the uniform ones the default takes."""
    _, hp, init, run = small_sac
    assert max(SMALL.batch_size, SMALL.warmup_steps) == SMALL.batch_size  # the same learning start below

    def run_with(**changes):
        t = sac.make_trainer(envs.make("pendulum"), dataclasses.replace(SMALL, **changes))
        return jax.jit(lambda s, hp: t.run(s, hp, 3))(jax.jit(t.init)(jax.random.key(3), hp), hp)

    policy, m_policy = run_with(warmup_actions="policy")
    none, m_none = run_with(warmup_steps=0)
    for x, y in zip(jax.tree_util.tree_leaves((policy.learner, policy.replay, policy.env_state.obs)),
                    jax.tree_util.tree_leaves((none.learner, none.replay, none.env_state.obs))):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(m_policy["critic_loss"], m_none["critic_loss"], rtol=1e-6)
    uniform, _ = run(init(jax.random.key(3), hp), hp)
    rows = SMALL.warmup_steps // SMALL.num_envs  # the warm-up's rows of the [rows, envs] buffer
    a_uniform = np.asarray(uniform.replay.data.action[:rows])
    a_policy = np.asarray(policy.replay.data.action[:rows])
    assert not np.allclose(a_uniform, a_policy)
    assert np.all(np.abs(a_policy) <= 1.0)


def test_warmup_actions_is_validated():
    with pytest.raises(ValueError, match=r"warmup_actions must be one of \['uniform', 'policy'\], got 'random'"):
        sac.make_trainer(envs.make("pendulum"), dataclasses.replace(SMALL, warmup_actions="random"))


def test_next_action_is_validated():
    with pytest.raises(ValueError, match=r"next_action must be one of \['policy', 'buffer'\], got 'stored'"):
        sac.make_trainer(envs.make("pendulum"), dataclasses.replace(SMALL, next_action="stored"))
    too_early = dataclasses.replace(SMALL, next_action="buffer", batch_size=4, warmup_steps=4)
    with pytest.raises(ValueError, match=r"next_action 'buffer' needs .* max\(batch_size, warmup_steps\) = 4 must be > num_envs \(4\)"):
        sac.make_trainer(envs.make("pendulum"), too_early)
    # the larger of the two counts: a batch of 16 with no warm-up is enough
    sac.make_trainer(envs.make("pendulum"), dataclasses.replace(SMALL, next_action="buffer", warmup_steps=0))


def test_next_action_from_the_buffer_replaces_the_policys_sample_in_the_critic_target():
    """The lecture's 4.4.2, as an ablation: with next_action given, the target critics value s' at
    the stored action where ``use`` is true; where it is false the update is the policy's own."""
    learner = sac.make_learner(SMALL, 3, 1)
    hp = as_float_arrays(HP)
    s = learner.init(jax.random.key(0), hp)
    batch = _random_batch(jax.random.key(1), 16, 3, 1)
    update = jax.jit(learner.update)
    key = jax.random.key(2)
    _, m_policy = update(s, batch, hp, key)
    stored = jnp.full((16, 1), 0.9)
    _, m_unused = update(s, batch, hp, key, (stored, jnp.zeros((16,), bool)))
    for k in m_policy:
        np.testing.assert_allclose(m_unused[k], m_policy[k], rtol=1e-6, err_msg=k)
    _, m_a = update(s, batch, hp, key, (stored, jnp.ones((16,), bool)))
    _, m_b = update(s, batch, hp, key, (-stored, jnp.ones((16,), bool)))
    assert abs(float(m_a["target_mean"]) - float(m_policy["target_mean"])) > 1e-6
    assert abs(float(m_a["target_mean"]) - float(m_b["target_mean"])) > 1e-6
    # the entropy term keeps the policy's sample: only the critics' argument changed
    np.testing.assert_allclose(m_a["entropy"], m_policy["entropy"], rtol=1e-6)


def test_next_action_buffer_trains_on_the_same_envs_stored_next_action():
    """The trainer's own update with next_action="buffer": after the buffer has wrapped and
    episodes have ended (5-step episodes), one iteration's critic target is the learner's update
    on the item and successor that sample_with_successor draws with the iteration's keys, with
    the policy's sample wherever the item ended its episode."""
    cfg = dataclasses.replace(SMALL, next_action="buffer", updates_per_iteration=1)
    trainer = sac.make_trainer(envs.make("pendulum", episode_length=5), cfg)
    hp = as_float_arrays(HP)
    state = jax.jit(trainer.init)(jax.random.key(4), hp)
    state, m = jax.jit(lambda s, hp: trainer.run(s, hp, 10))(state, hp)  # 80 transitions into 64 slots
    assert int(state.replay.size) == cfg.buffer_capacity and np.all(np.isfinite(np.asarray(m["critic_loss"])))
    new, m1 = jax.jit(trainer.iteration)(state, hp)
    # the iteration's keys, as sac.make_trainer splits them: (next, collect, update), then per update
    # (next, sample, update)
    k_update = jax.random.split(state.key, 3)[2]
    _, k_sample, k_upd = jax.random.split(k_update, 3)
    item, succ = trainer.buffer.sample_with_successor(new.replay, k_sample, cfg.batch_size, cfg.num_envs)
    ended = np.asarray(item.termination + item.truncation) > 0
    assert ended.any() and not ended.all()
    # each successor is the same env's next step: its obs is the item's next_obs unless an episode ended
    np.testing.assert_allclose(np.asarray(succ.obs)[~ended], np.asarray(item.next_obs)[~ended], rtol=1e-6)
    _, m_manual = trainer.learner.update(state.learner, item, hp, k_upd, (succ.action, jnp.asarray(~ended)))
    np.testing.assert_allclose(m1["target_mean"], m_manual["target_mean"], rtol=1e-5)
    np.testing.assert_allclose(m1["critic_loss"], m_manual["critic_loss"], rtol=1e-5)
    _, m_policy = trainer.learner.update(state.learner, item, hp, k_upd)
    assert abs(float(m1["target_mean"]) - float(m_policy["target_mean"])) > 1e-6
