"""Tests of the Gymnasium-v5 locomotion tasks (envs/locomotion.py) and the brax/playground adapters.

Two kinds of test:

* rule tests call a task's ``observation``/``reward`` on hand-made physics states (plain arrays,
  no simulation), so every threshold and weight is checked exactly and costs no compilation;
* one simulated step per task on each physics backend (MJX and native; one jitted reset and one
  jitted step, two envs in a batch, shared through a session fixture): the reward is recomputed by hand from the physics the env returns,
  the termination of a state made unhealthy on purpose is checked, and the physics is compared
  with native MuJoCo stepping the same model from the same state, which also checks the sensors
  against the quantities Gymnasium reads (body ``xpos``, ``mass_center``, ``qfrc_actuator``).
"""

from __future__ import annotations

import importlib.util
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from rl_jax.wrappers import BatchedEnv
from envs import locomotion

OBS_SIZE = {"hopper": 11, "halfcheetah": 17, "walker2d": 17, "ant": 27, "humanoid": 62}
DT = {"hopper": 0.008, "halfcheetah": 0.05, "walker2d": 0.008, "ant": 0.05, "humanoid": 0.015}
TASKS = sorted(OBS_SIZE)


def phys(qpos, qvel=None, ctrl=None, sensordata=None, nu=0):
    """A hand-made physics state: only the fields a task may read."""
    qpos = jnp.asarray(qpos, jnp.float32)
    if qvel is None:  # planar models: nv = nq; free-joint models (ant 15, humanoid 24): nv = nq - 1
        qvel = jnp.zeros(qpos.shape[0] - (1 if qpos.shape[0] in (15, 24) else 0))
    return types.SimpleNamespace(
        qpos=qpos,
        qvel=jnp.asarray(qvel, jnp.float32),
        ctrl=jnp.zeros(nu) if ctrl is None else jnp.asarray(ctrl, jnp.float32),
        sensordata=jnp.zeros(3) if sensordata is None else jnp.asarray(sensordata, jnp.float32),
        act=jnp.zeros(0),
        time=jnp.zeros(()),
    )


def rew(task, prev, nxt, dt):
    r, term, metrics = task.reward(prev, nxt, dt)
    return float(r), float(term), {k: float(v) for k, v in metrics.items()}


# --------------------------------------------------------------------------- sizes and fields


@pytest.mark.parametrize("name", TASKS)
def test_observation_and_action_sizes_and_dt(name):
    env = envs.make(name)
    assert env.observation_size == OBS_SIZE[name]
    assert env.action_size == {"hopper": 3, "halfcheetah": 6, "walker2d": 6, "ant": 8, "humanoid": 17}[name]
    assert env.unwrapped.dt == pytest.approx(DT[name])
    assert env.episode_length == 1000


def test_v5_defaults_are_overridable_fields():
    f = envs.task_fields("humanoid")
    assert (f["forward_reward_weight"], f["ctrl_cost_weight"], f["healthy_reward"]) == (1.25, 0.1, 5.0)
    assert f["healthy_z_range"] == (1.0, 2.0) and f["reset_noise_scale"] == 1e-2 and f["frame_skip"] == 5
    assert envs.task_fields("ant")["ctrl_cost_weight"] == 0.5
    assert envs.task_fields("hopper")["healthy_z_range"] == (0.7, float("inf"))
    env = envs.make("hopper", ctrl_cost_weight=0.5, exclude_current_positions_from_observation=False)
    assert env.unwrapped.task.ctrl_cost_weight == 0.5
    assert env.observation_size == 12  # x position kept
    assert envs.make("ant", exclude_current_positions_from_observation=False).observation_size == 29
    with pytest.raises(ValueError, match="contact_cost_weight"):
        envs.make("ant", contact_cost_weight=1e-3)  # deliberately not modelled


# --------------------------------------------------------------------------- rules, no physics


def test_hopper_rules():
    t = locomotion.Hopper()
    dt = 0.008
    rest = [0.0, 1.25, 0.0, 0.0, 0.0, 0.0]
    prev = phys(rest, nu=3)
    # moved 0.08 m in one step: x_velocity = 0.08 / 0.008 = 10; ctrl cost 1e-3 * (0.25 + 0.25 + 1)
    moved = phys([0.08, 1.25, 0.0, 0.0, 0.0, 0.0], ctrl=[0.5, -0.5, 1.0])
    r, term, m = rew(t, prev, moved, dt)
    assert r == pytest.approx(10.0 + 1.0 - 1.5e-3, rel=1e-5) and term == 0.0
    assert m["reward_forward"] == pytest.approx(10.0, rel=1e-5) and m["reward_survive"] == 1.0
    assert m["reward_ctrl"] == pytest.approx(-1.5e-3, rel=1e-5)

    def healthy(qpos, qvel=np.zeros(6), **kw):
        r, term, m = rew(locomotion.Hopper(**kw), prev, phys(qpos, qvel), dt)
        assert term == (0.0 if m["reward_survive"] else 1.0) or not kw.get("terminate_when_unhealthy", True)
        return m["reward_survive"] == 1.0

    assert healthy([0, 0.71, 0, 0, 0, 0])
    assert not healthy([0, 0.70, 0, 0, 0, 0])  # open interval (0.7, inf)
    assert not healthy([0, 1.25, 0.2, 0, 0, 0]) and healthy([0, 1.25, 0.19, 0, 0, 0])
    assert not healthy([0, 1.25, -0.2, 0, 0, 0])
    assert not healthy([0, 1.25, 0, -100.0, 0, 0])  # qpos[2:] within (-100, 100)
    assert not healthy(rest, np.array([100.0, 0, 0, 0, 0, 0]))  # qvel[0] is in the state vector too
    assert healthy([500.0, 1.25, 0, 0, 0, 0], np.array([99.0, 0, 0, 0, 0, 0]))  # x itself is not
    # terminate_when_unhealthy=False: no termination, and (v5) no healthy reward while unhealthy
    r, term, m = rew(locomotion.Hopper(terminate_when_unhealthy=False), prev, phys([0, 0.5, 0, 0, 0, 0]), dt)
    assert term == 0.0 and m["reward_survive"] == 0.0
    _, term, _ = rew(t, prev, phys([0, 0.5, 0, 0, 0, 0]), dt)
    assert term == 1.0
    # observation: qpos[1:], then qvel clipped to +-10
    obs = np.asarray(t.observation(phys([7.0, 1.2, 0.1, 0.2, 0.3, 0.4], [1.0, -20.0, 30.0, 4.0, 5.0, -6.0])))
    np.testing.assert_allclose(obs, [1.2, 0.1, 0.2, 0.3, 0.4, 1.0, -10.0, 10.0, 4.0, 5.0, -6.0], rtol=1e-6)


def test_walker2d_rules():
    t = locomotion.Walker2d()
    prev = phys(np.zeros(9).tolist(), nu=6)

    def healthy(z, angle):
        q = np.zeros(9)
        q[1], q[2] = z, angle
        _, term, m = rew(t, prev, phys(q.tolist(), ctrl=np.zeros(6)), 0.008)
        assert term == 1.0 - m["reward_survive"]
        return m["reward_survive"] == 1.0

    assert healthy(1.25, 0.0) and healthy(0.81, 0.99) and healthy(1.99, -0.99)
    assert not healthy(0.8, 0.0) and not healthy(2.0, 0.0)  # (0.8, 2.0) open
    assert not healthy(1.25, 1.0) and not healthy(1.25, -1.0)  # (-1, 1) open
    # reward: 0.04 m / 0.008 s = 5; ctrl cost 1e-3 * 6 * 0.25
    q = np.zeros(9)
    q[:3] = 0.04, 1.25, 0.0
    start = phys(np.r_[0, 1.25, np.zeros(7)].tolist())
    r, _, _ = rew(t, start, phys(q.tolist(), ctrl=np.full(6, 0.5)), 0.008)
    assert r == pytest.approx(5.0 + 1.0 - 1.5e-3, rel=1e-5)
    obs = np.asarray(t.observation(phys(np.arange(9.0).tolist(), np.arange(9.0) * 3 - 12)))
    np.testing.assert_allclose(obs, np.r_[np.arange(1.0, 9.0), np.clip(np.arange(9.0) * 3 - 12, -10, 10)])


def test_halfcheetah_rules():
    t = locomotion.HalfCheetah()
    q = np.zeros(9)
    q[0] = 0.25  # 0.25 m in 0.05 s = 5 m/s
    crazy = phys(np.r_[0.25, -5.0, 3.0, np.zeros(6)].tolist(), np.full(9, 1e3), ctrl=np.full(6, 1.0))
    r, term, m = rew(t, phys(np.zeros(9).tolist()), crazy, 0.05)
    assert term == 0.0 and "reward_survive" not in m  # never terminates, no healthy bonus
    assert r == pytest.approx(5.0 - 0.1 * 6, rel=1e-5)
    obs = np.asarray(t.observation(crazy))
    np.testing.assert_allclose(obs, np.r_[-5.0, 3.0, np.zeros(6), np.full(9, 1e3)])  # no clipping


def test_ant_rules():
    t = locomotion.Ant()
    qpos0 = np.r_[0, 0, 0.75, 1, 0, 0, 0, np.zeros(8)]

    def step_to(z=0.75, qvel=None, xy_before=(0, 0), xy_after=(0, 0), ctrl=np.zeros(8), task=t):
        q = qpos0.copy()
        q[2] = z
        prev = phys(qpos0.tolist(), sensordata=[*xy_before, 0.75])
        nxt = phys(q.tolist(), np.zeros(14) if qvel is None else qvel, ctrl=ctrl, sensordata=[*xy_after, z])
        return rew(task, prev, nxt, 0.05)

    # x velocity from the torso position sensor (not qpos): 0.1 m / 0.05 s = 2; ctrl 0.5 * 8 * 0.25
    r, term, m = step_to(xy_before=(1.0, 0.0), xy_after=(1.1, 0.3), ctrl=np.full(8, 0.5))
    assert r == pytest.approx(2.0 + 1.0 - 1.0, rel=1e-5) and term == 0.0
    assert m["y_velocity"] == pytest.approx(6.0, rel=1e-5)
    for z, ok in [(0.2, True), (1.0, True), (0.199, False), (1.001, False), (0.5, True)]:
        _, term, m = step_to(z=z)
        assert (m["reward_survive"] == 1.0) == ok and term == (0.0 if ok else 1.0), z  # [0.2, 1] closed
    qv = np.zeros(14)
    qv[3] = np.nan
    _, term, m = step_to(qvel=qv)
    assert term == 1.0 and m["reward_survive"] == 0.0
    _, term, m = step_to(z=0.1, task=locomotion.Ant(terminate_when_unhealthy=False))
    assert term == 0.0 and m["reward_survive"] == 0.0
    q = np.arange(15.0)
    obs = np.asarray(t.observation(phys(q.tolist(), np.arange(14.0) + 100)))
    np.testing.assert_allclose(obs, np.r_[np.arange(2.0, 15.0), np.arange(14.0) + 100])


def test_humanoid_rules():
    t = locomotion.Humanoid()
    qpos0 = np.r_[0, 0, 1.4, 1, 0, 0, 0, np.zeros(17)]

    def step_to(z=1.4, com_before=(0, 0), com_after=(0, 0), ctrl=np.zeros(17)):
        q = qpos0.copy()
        q[2] = z
        prev = phys(qpos0.tolist(), sensordata=[*com_before, 1.0])
        nxt = phys(q.tolist(), np.zeros(23), ctrl=ctrl, sensordata=[*com_after, 1.0])
        return rew(t, prev, nxt, 0.015)

    # centre-of-mass x velocity 0.03 m / 0.015 s = 2 -> 1.25 * 2; ctrl cost 0.1 * 17 * 0.4**2
    r, term, m = step_to(com_before=(0.5, 0), com_after=(0.53, 0), ctrl=np.full(17, 0.4))
    assert r == pytest.approx(2.5 + 5.0 - 0.1 * 17 * 0.16, rel=1e-5) and term == 0.0
    for z, ok in [(1.0, False), (1.001, True), (1.999, True), (2.0, False), (0.6, False)]:
        _, term, m = step_to(z=z)
        assert (m["reward_survive"] == 5.0) == ok and term == (0.0 if ok else 1.0), z  # (1, 2) open


def test_humanoid_actuator_forces_match_mujoco():
    """obs[45:] = qfrc_actuator[6:] rebuilt from ctrl; compared with MuJoCo's own (native)."""
    t = locomotion.Humanoid()
    m = t.model()
    d = mujoco.MjData(m)
    d.ctrl[:] = np.linspace(-0.4, 0.4, m.nu)
    mujoco.mj_forward(m, d)
    p = phys(d.qpos.tolist(), d.qvel, ctrl=d.ctrl)
    obs = np.asarray(t.observation(p))
    np.testing.assert_allclose(obs[:22], d.qpos[2:], rtol=1e-6)
    np.testing.assert_allclose(obs[22:45], d.qvel, atol=1e-6)
    np.testing.assert_allclose(obs[45:], d.qfrc_actuator[6:], rtol=1e-5, atol=1e-5)
    assert np.abs(obs[45:]).max() > 10  # gears 25..300: not trivially zero


# --------------------------------------------------------------------------- one simulated step


@pytest.fixture(scope="module")
def compiled(compiled_env):
    """Per task: (env, jit(vmap(reset)), jit(vmap(step))), shared with the contract tests."""
    return compiled_env


def _np(x):
    return np.asarray(x, np.float64)


def _expected_ctrl(model, action):
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    return lo + (np.clip(action, -1, 1) + 1) / 2 * (hi - lo)


def _mass_center_xy(model, data):
    return (model.body_mass @ data.xipos / model.body_mass.sum())[:2]


def _native_step(model, qpos, qvel, ctrl, frame_skip):
    """Gymnasium's do_simulation on the same model: returns the MjData after the step."""
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(model, d)
    before = d.xpos[1].copy(), _mass_center_xy(model, d)
    d.ctrl[:] = ctrl
    for _ in range(frame_skip):
        mujoco.mj_step(model, d)
    return before, d


# (index into qpos, value) that makes the task's state unhealthy; None: it cannot fail
UNHEALTHY = {
    "hopper": (1, 0.5), "walker2d": (1, 0.5), "ant": (2, 1.5), "humanoid": (2, 2.5), "halfcheetah": None
}
NOISE = {"hopper": ("u", "u", 5e-3), "walker2d": ("u", "u", 5e-3), "halfcheetah": ("u", "n", 0.1),
         "ant": ("u", "n", 0.1), "humanoid": ("u", "u", 1e-2)}


@pytest.mark.parametrize("backend", ["mjx", "native"])
@pytest.mark.parametrize("name", TASKS)
def test_simulated_step(name, backend, compiled):
    env, reset, step = compiled(name, backend)
    inner = env.unwrapped
    task, model = inner.task, inner.mj_model
    dt, nu = inner.dt, model.nu
    qpos0 = model.qpos0

    s0 = reset(jax.random.split(jax.random.key(3), 2))
    q, v = _np(s0.physics.qpos), _np(s0.physics.qvel)

    # reset noise: qpos0 + U(-s, s); qvel U(-s, s) or s * N(0, 1); the two envs differ
    _, vdist, s = NOISE[name]
    assert np.all(np.abs(q - qpos0) <= s + 1e-6) and np.abs(q - qpos0).max() > s / 10
    if vdist == "u":
        assert np.all(np.abs(v) <= s + 1e-6)
    else:
        assert np.abs(v).max() > s and np.all(np.abs(v) < 6 * s)  # Gaussian: beyond s, not wild
    assert not np.allclose(q[0], q[1])
    if name in ("hopper", "walker2d"):
        assert np.all(np.abs(q[:, 1] - 1.25) <= s + 1e-6)  # qpos[1] is the torso height, as Gymnasium
    assert np.all(_np(s0.reward) == 0) and np.all(_np(s0.done) == 0)

    # step: env 0 healthy with an in-range action, env 1 with an out-of-range action (clipped)
    # and, where the task can fail, a state made unhealthy on purpose
    a = np.stack([np.linspace(-0.9, 0.7, nu), np.linspace(2.0, -2.0, nu)]).astype(np.float32)
    physics = s0.physics
    if UNHEALTHY[name] is not None:
        i, val = UNHEALTHY[name]
        physics = physics.replace(qpos=physics.qpos.at[1, i].set(val))
    s0 = s0.replace(physics=physics)
    s1 = step(s0, jnp.asarray(a))
    p0, p1 = s0.physics, s1.physics

    ctrl = _np(p1.ctrl)
    expected_ctrl = [_expected_ctrl(model, a[0]), _expected_ctrl(model, a[1])]
    np.testing.assert_allclose(ctrl, expected_ctrl, rtol=1e-6, atol=1e-7)
    assert np.all(_np(s1.info["steps"]) == 1) and np.all(_np(s1.info["truncation"]) == 0)

    # reward recomputed by hand from the physics the env returned
    if name in ("ant", "humanoid"):
        x_vel = (_np(p1.sensordata)[:, 0] - _np(p0.sensordata)[:, 0]) / dt
    else:
        x_vel = (_np(p1.qpos)[:, 0] - _np(p0.qpos)[:, 0]) / dt
    expected = task.forward_reward_weight * x_vel - task.ctrl_cost_weight * (ctrl**2).sum(1)
    healthy = np.array([1.0, 0.0 if UNHEALTHY[name] else 1.0])
    if name != "halfcheetah":
        expected += task.healthy_reward * healthy
    np.testing.assert_allclose(_np(s1.reward), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(_np(s1.done), 1.0 - healthy)
    np.testing.assert_allclose(_np(s1.metrics["x_velocity"]), x_vel, rtol=1e-4, atol=1e-4)

    # observation layout from the physics
    qn, vn = _np(p1.qpos), _np(p1.qvel)
    if name in ("hopper", "walker2d"):
        obs = np.concatenate([qn[:, 1:], np.clip(vn, -10, 10)], 1)
    elif name == "halfcheetah":
        obs = np.concatenate([qn[:, 1:], vn], 1)
    else:
        obs = np.concatenate([qn[:, 2:], vn], 1)
        if name == "humanoid":
            dofs = model.jnt_dofadr[model.actuator_trnid[:, 0]]
            qfrc = np.zeros((2, model.nv))
            qfrc[:, dofs] = ctrl * model.actuator_gear[:, 0]
            obs = np.concatenate([obs, qfrc[:, 6:]], 1)
    np.testing.assert_allclose(_np(s1.obs), obs, rtol=1e-6, atol=1e-6)

    # against native MuJoCo (float64, same model and solver settings) from env 0's state: the
    # physics and the Gymnasium reward, with Gymnasium's own x (qpos[0], torso xpos, mass centre)
    before, d = _native_step(model, _np(p0.qpos)[0], _np(p0.qvel)[0], ctrl[0], task.frame_skip)
    xpos_before, com_before = before
    np.testing.assert_allclose(_np(p1.qpos)[0], d.qpos, atol=1e-5)  # seen: < 2e-6
    if name == "ant":
        np.testing.assert_allclose(_np(p0.sensordata)[0], xpos_before, atol=1e-5)  # sensor = xpos
        # the lagged xpos (here about 5e-3 m away from qpos[:3]), as Gymnasium reads it
        np.testing.assert_allclose(_np(p1.sensordata)[0], d.xpos[1], atol=1e-5)
        gym_x_vel = (d.xpos[1][0] - xpos_before[0]) / dt
    elif name == "humanoid":
        np.testing.assert_allclose(_np(p0.sensordata)[0][:2], com_before, atol=1e-5)  # = mass_center
        np.testing.assert_allclose(_np(p1.sensordata)[0][:2], _mass_center_xy(model, d), atol=1e-5)
        np.testing.assert_allclose(_np(s1.obs)[0][45:], d.qfrc_actuator[6:], rtol=1e-5, atol=1e-4)
        gym_x_vel = (_mass_center_xy(model, d)[0] - com_before[0]) / dt
    else:
        gym_x_vel = (d.qpos[0] - _np(p0.qpos)[0][0]) / dt
    gym_reward = task.forward_reward_weight * gym_x_vel - task.ctrl_cost_weight * (d.ctrl**2).sum()
    if name != "halfcheetah":
        gym_reward += task.healthy_reward
    assert float(s1.reward[0]) == pytest.approx(gym_reward, rel=1e-3, abs=1e-3)


# --------------------------------------------------------------------------- adapters


def test_brax_env_through_make(brax_inverted_pendulum):
    env = envs.make("brax:inverted_pendulum")
    brax_env = env.unwrapped.brax_env
    assert env.observation_size == 4 and env.action_size == brax_env.action_size == 1  # obs = q, qd
    assert env.episode_length == 1000
    # shapes and types of one unbatched step, traced without compiling
    s = jax.eval_shape(env.reset, jax.random.key(0))
    assert s.obs.shape == (4,) and s.physics.qpos.shape == (brax_env.sys.q_size(),)  # physics = brax's pipeline_state
    s = jax.eval_shape(env.step, s, jnp.zeros((1,), jnp.float32))
    assert s.obs.shape == (4,) and s.reward.dtype == jnp.float32 and s.done.dtype == jnp.float32
    # brax's state carries a weak type (info["time_out"]); the batched step a trainer runs
    # strips it, so a jitted step fed its own output compiles once
    assert any(x.weak_type for x in jax.tree_util.tree_leaves(s))
    benv = BatchedEnv(env, 2)
    bstep = jax.jit(benv.step)
    key = jax.random.key(1)
    bs0 = jax.jit(benv.reset)(key)
    assert np.all(np.asarray(bs0.info["steps"]) == 0)
    bs1 = bstep(bs0, jnp.full((2, 1), 0.3, jnp.float32))
    assert np.all(np.isfinite(np.asarray(bs1.reward))) and np.all(np.asarray(bs1.info["steps"]) == 1)
    # the action reaches brax unchanged and brax maps it itself: [-1, 1] -> ctrlrange [-3, 3]
    np.testing.assert_allclose(np.asarray(bs1.physics.ctrl[:, 0]), 0.9, rtol=1e-5)
    bs = bs1
    for _ in range(2):
        bs = bstep(bs, jnp.zeros((2, 1), jnp.float32))
    assert bstep._cache_size() == 1
    # env 0 equals brax's own env stepped directly from the same reset key
    _, brax_reset, brax_step = brax_inverted_pendulum  # brax's own env, jitted once per session
    k_env0 = jax.random.split(jax.random.split(key)[0], 2)[0]  # BatchedEnv.reset's key of env 0
    b0 = brax_reset(k_env0)
    np.testing.assert_allclose(np.asarray(bs0.obs[0]), np.asarray(b0.obs), rtol=1e-6, atol=1e-7)
    b = brax_step(b0, jnp.full((1,), 0.3))
    first = jax.tree_util.tree_map(lambda x: x[0], bs1)
    np.testing.assert_allclose(np.asarray(first.obs), np.asarray(b.obs), rtol=1e-6, atol=1e-7)
    assert float(first.reward) == float(b.reward) and float(first.done) == float(b.done)
    assert not np.allclose(np.asarray(first.obs), np.asarray(b0.obs))


class _CarriesDone:
    """A brax env in the manner of brax's halfcheetah: it never ends an episode itself, and its
    step returns the done it was given (no physics: a counter)."""

    action_size, dt = 1, 0.05

    def reset(self, key):
        from brax.envs.base import State

        return State(pipeline_state=jnp.zeros(()), obs=jnp.zeros((2,)), reward=jnp.zeros(()),
                     done=jnp.zeros(()), metrics={}, info={})

    def step(self, state, action):
        t = state.pipeline_state + 1.0
        return state.replace(pipeline_state=t, obs=jnp.stack([t, action[0]]), reward=jnp.ones(()))


def test_a_brax_env_that_carries_done_ends_episodes_only_at_the_time_limit():
    """After a time limit and its reset, the next step of such an env starts undone: else every
    later step would count as a termination (no bootstrapping, one-step episodes), as it did for
    our trainers on brax's halfcheetah."""
    from envs.adapters import BraxEnv
    from envs.base import TimeLimit

    benv = BatchedEnv(TimeLimit(BraxEnv(_CarriesDone(), "carries_done"), 3), 2)
    state, step = benv.reset(jax.random.key(0)), jax.jit(benv.step)
    done, truncation, final_length = [], [], []
    for _ in range(8):
        state = step(state, jnp.ones((2, 1)))
        done.append(float(state.done[0]))
        truncation.append(float(state.info["truncation"][0]))
        final_length.append(int(state.info["final_length"][0]))
    assert done == [0, 0, 1, 0, 0, 1, 0, 0]
    assert truncation == done  # time limits, never terminations
    assert final_length == [1, 2, 3, 1, 2, 3, 1, 2]


def test_the_backend_a_brax_run_records_rebuilds_its_env(brax_inverted_pendulum):
    """A run on a brax env records its env's backend, "brax"; resuming, evaluating or rendering
    the run builds the env from that record, so the name must be accepted for brax's envs."""
    from rl_jax.config import env_backend, make_env

    recorded = env_backend(envs.make("brax:inverted_pendulum"))
    assert recorded == "brax" and envs.backend_for("brax:inverted_pendulum", recorded) == "brax"
    assert env_backend(make_env("brax:inverted_pendulum", {}, recorded)) == "brax"
    with pytest.raises(ValueError, match="unknown backend 'playground'"):
        envs.backend_for("brax:inverted_pendulum", "playground")
    with pytest.raises(ValueError, match="unknown backend 'brax'"):
        envs.backend_for("hopper", "brax")


def test_adapter_errors():
    with pytest.raises(ValueError, match=r"unknown brax env 'no_such_env'.*'ant'"):
        envs.make("brax:no_such_env")
    if importlib.util.find_spec("mujoco_playground") is not None:
        pytest.skip("mujoco_playground is installed")
    msg = r"playground:CartpoleBalance needs the optional package mujoco_playground \(pip install playground\)"
    with pytest.raises(ImportError, match=msg):
        envs.make("playground:CartpoleBalance")


def test_playground_adapter_with_a_stand_in_package(monkeypatch):
    """The Playground adapter against a tiny stand-in for mujoco_playground's documented API
    (registry.ALL_ENVS / get_default_config / load; State(data, obs, reward, done, metrics, info))."""
    from flax import struct
    from ml_collections import config_dict

    @struct.dataclass
    class State:
        data: jax.Array
        obs: dict
        reward: jax.Array
        done: jax.Array
        metrics: dict
        info: dict

    class Counter:  # obs is a dict whose "state" entry counts steps; info["n"] too
        action_size, dt = 2, 0.02
        observation_size = {"state": (3,), "privileged_state": (5,)}

        def reset(self, key):
            z = jnp.zeros(())
            return State(jnp.zeros(1), {"state": jnp.zeros(3), "privileged_state": jnp.ones(5)}, z, z,
                         {"m": z}, {"n": jnp.zeros((), jnp.int32)})

        def step(self, s, action):
            obs = {"state": s.obs["state"] + 1.0, "privileged_state": s.obs["privileged_state"]}
            info = {**s.info, "n": s.info["n"] + 1}
            return s.replace(data=s.data + action.sum(), obs=obs, reward=jnp.ones(()), info=info)

    def default_config(name):
        return config_dict.create(episode_length=1000, ctrl_dt=0.02, reward=config_dict.create(scale=1.0))

    loaded = {}

    def load(name, config=None, config_overrides=None):
        loaded["config"] = config
        return Counter()

    registry = types.SimpleNamespace(ALL_ENVS=("Counter",), get_default_config=default_config, load=load)
    pkg = types.ModuleType("mujoco_playground")
    pkg.registry, pkg.State = registry, State
    monkeypatch.setitem(__import__("sys").modules, "mujoco_playground", pkg)
    monkeypatch.setitem(__import__("sys").modules, "mujoco_playground.registry", registry)

    from envs import adapters

    _, length = adapters.make_playground("Counter", episode_length=500)
    assert length == 500  # the default time limit follows the (overridden) config
    env = envs.make("playground:Counter", **{"reward.scale": 2.0})  # dotted config keys
    assert env.episode_length == 1000 and loaded["config"].reward.scale == 2.0
    assert env.observation_size == 3 and env.action_size == 2
    s = env.reset(jax.random.key(0))
    s = env.step(env.step(s, jnp.ones(2)), jnp.ones(2))
    np.testing.assert_allclose(np.asarray(s.obs), [2.0, 2.0, 2.0])  # the dict obs went round twice
    assert int(s.info["n"]) == 2 and int(s.info["steps"]) == 2 and float(s.physics[0]) == 4.0
    np.testing.assert_allclose(np.asarray(s.info["playground_obs"]["privileged_state"]), np.ones(5))
    with pytest.raises(ValueError, match="unknown playground env 'Nope'"):
        envs.make("playground:Nope")
