"""Our locomotion task definitions against Gymnasium's MuJoCo v5 environments, step for step.

Our tasks run on brax's MJCF, which differs from Gymnasium's XML on purpose (the collision
sets, the solver iterations, the integrator: see ``envs/locomotion.py``); trajectories on the
two models part within a few steps, so comparing them would test nothing. To compare the
*definitions* (observation, reward and its terms, termination, reset layout) we run our task
classes, unchanged but for the MJCF they load (``_spec``), on Gymnasium's own XML, on the
native backend, and drive Gymnasium's env (``gymnasium.make("Hopper-v5")`` ...) from the same
initial state with the same controls.

Two settings make the runs comparable, and the test says why:

* our native backend starts MuJoCo's constraint solver cold at every env step
  (``mujoco.rollout`` takes a warm start in but gives none back; ``envs/native.py``), so
  Gymnasium's ``qacc_warmstart`` is cleared before each of its steps too. With that, the
  physics is the same computation, and the float64 states agree bit for bit; the
  warm-start difference itself is measured and bounded in ``test_warm_start_matters_little``;
* Ant and Humanoid measure forward speed from a body position after ``mj_step`` (torso
  ``xpos``, ``mass_center``). Under Euler (brax's models) that is the kinematics at the start
  of the last substep, which our position sensors give exactly (``tests/test_locomotion.py``
  checks it on brax's models). Under RK4, which Gymnasium's XML selects, ``xpos`` is left by
  the last Runge-Kutta stage instead, which no sensor reports; so these two run with the Euler
  integrator on both sides (the planar tasks, whose x is ``qpos[0]``, keep RK4);
* deliberate differences of definition: Ant and Humanoid drop Gymnasium's contact cost and its
  cfrc_ext/cinert/cvel observations (no backend-neutral source), so Gymnasium is made with
  ``contact_cost_weight=0`` and those observations off, and our reward is compared with that.

Gymnasium feeds ``action`` straight into ``data.ctrl`` and costs it; ours maps [-1, 1] onto the
ctrlrange and costs the applied ctrl, so Gymnasium gets our applied ctrl as its action.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")  # a dev dependency (pyproject.toml)

import envs  # noqa: E402
from envs.native import NativeEnv  # noqa: E402

_ASSETS = os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets")

# our task -> (Gymnasium id, Gymnasium's XML, options for gymnasium.make, steps to compare)
GYM = {
    "hopper": ("Hopper-v5", "hopper.xml", {}, 100),
    "halfcheetah": ("HalfCheetah-v5", "half_cheetah.xml", {}, 40),
    "walker2d": ("Walker2d-v5", "walker2d_v5.xml", {}, 100),
    # deliberate: no contact cost, no cfrc_ext observation (see envs/locomotion.py)
    "ant": ("Ant-v5", "ant.xml", {"include_cfrc_ext_in_observation": False, "contact_cost_weight": 0.0}, 100),
    "humanoid": ("Humanoid-v5", "humanoid.xml", {
        "include_cinert_in_observation": False, "include_cvel_in_observation": False,
        "include_cfrc_ext_in_observation": False, "contact_cost_weight": 0.0}, 100),
}
METRICS = ("reward_forward", "reward_ctrl", "reward_survive", "x_velocity")


@pytest.fixture(autouse=True)
def _in_tmp_path(tmp_path, monkeypatch):
    # MuJoCo writes MUJOCO_LOG.TXT into the working directory when Gymnasium compiles its
    # half_cheetah.xml (a deprecated compiler attribute): keep it out of the checkout
    monkeypatch.chdir(tmp_path)


EULER = ("ant", "humanoid")  # see the module docstring


def _on_gymnasium_model(name: str):
    """Our task class ``name``, loading Gymnasium's XML instead of brax's."""
    task_cls = type(envs.make(name, backend="mjx").unwrapped.task)
    xml = os.path.join(_ASSETS, GYM[name][1])

    def spec(self):
        s = mujoco.MjSpec.from_file(xml)
        if name in EULER:
            s.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
        return s

    return type(f"Gymnasium{task_cls.__name__}", (task_cls,), {"_spec": spec})()


def _gymnasium(name, seed):
    gym_id, _, options, _ = GYM[name]
    g = gymnasium.make(gym_id, **options).unwrapped
    if name in EULER:
        g.model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    g.reset(seed=seed)
    return g


def _float64_state(env, physics):
    bits = np.asarray(physics.full_state)
    off = 1  # mjSTATE_FULLPHYSICS: time, then qpos, then qvel
    state = bits.view(np.float64)
    nq, nv = env.mj_model.nq, env.mj_model.nv
    return state[off : off + nq], state[off + nq : off + nq + nv]


def _run_both(name, seed, clear_warmstart=True, gym_twin=False):
    gym_id, _, options, steps = GYM[name]
    env = NativeEnv(_on_gymnasium_model(name), num_threads=1)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    g = _gymnasium(name, seed)
    s = reset(jax.random.key(seed))
    qpos0 = np.asarray(s.physics.qpos, np.float64)
    qvel0 = np.asarray(s.physics.qvel, np.float64)
    g.set_state(qpos0, qvel0)
    twin = None
    if gym_twin:  # a second Gymnasium env, its warm start left alone
        twin = _gymnasium(name, seed)
        twin.set_state(qpos0, qvel0)
    return env, g, twin, s, step, steps


@pytest.mark.parametrize("name", sorted(GYM))
def test_same_observations_rewards_and_terminations_as_gymnasium_v5(name):
    env, g, _, s, step, steps = _run_both(name, seed=1)
    assert env.observation_size == g.observation_space.shape[0]
    assert env.dt == pytest.approx(g.dt)
    np.testing.assert_allclose(np.asarray(s.obs), g._get_obs(), rtol=1e-6, atol=1e-6)

    rng = np.random.default_rng(0)
    terminated_at = None
    for t in range(steps):
        action = rng.uniform(-1.0, 1.0, env.action_size).astype(np.float32)
        s = step(s, jnp.asarray(action))
        ctrl = np.asarray(s.physics.ctrl, np.float64)
        g.data.qacc_warmstart[:] = 0.0  # as our native backend: the solver starts cold each env step
        obs, reward, terminated, _, info = g.step(ctrl)

        # the physics is the same computation: the float64 states agree bit for bit
        qpos, qvel = _float64_state(env, s.physics)
        np.testing.assert_array_equal(qpos, g.data.qpos, err_msg=f"{name} step {t}")
        np.testing.assert_array_equal(qvel, g.data.qvel, err_msg=f"{name} step {t}")
        # the definitions: observation, reward (and its terms), termination; float32 on our side
        np.testing.assert_allclose(np.asarray(s.obs), obs, rtol=1e-6, atol=1e-5, err_msg=f"{name} step {t}")
        assert float(s.reward) == pytest.approx(reward, rel=1e-5, abs=2e-4), (name, t)
        for k in METRICS:
            if k in info:
                assert float(s.metrics[k]) == pytest.approx(info[k], rel=1e-5, abs=2e-4), (name, t, k)
        assert float(s.done) == float(terminated), (name, t)
        if terminated:
            terminated_at = t
            break
    if name == "halfcheetah":
        assert terminated_at is None  # it never terminates
    else:  # random actions topple these within the horizon: the unhealthy rule was exercised
        assert terminated_at is not None, f"{name}: no termination in {steps} steps"


def test_warm_start_matters_little():
    """The one physics change we impose on Gymnasium above, measured on its envs as shipped:
    a cold solver start at each env step against Gymnasium's warm one, over each task's
    horizon (or until it terminates), from the same state with the same controls."""
    worst = {}
    for name, (gym_id, _, options, steps) in GYM.items():
        cold, warm = (gymnasium.make(gym_id, **options).unwrapped for _ in range(2))
        cold.reset(seed=4)
        warm.reset(seed=4)
        rng = np.random.default_rng(5)
        worst[name] = 0.0
        for _ in range(steps):
            ctrl = rng.uniform(*cold.model.actuator_ctrlrange.T)
            cold.data.qacc_warmstart[:] = 0.0
            a, _, terminated, *_ = cold.step(ctrl)
            b, *_ = warm.step(ctrl)
            worst[name] = max(worst[name], float(np.abs(a - b).max()))
            if terminated:
                break
    assert max(worst.values()) < 1e-3, worst
    assert max(worst.values()) > 0.0, worst  # it does change something (unconverged solves)
