"""Small, fast tasks for learning tests and the README's main job (MJCF written here).

``pendulum``
    Swing-up of a rigid rod (length 1 m, mass 1 kg, hinged at one end) with a motor too weak
    to lift it straight up (2 N·m against up to 4.9 N·m of gravity torque), so the policy has
    to pump energy first. The dynamics equal Gymnasium's ``Pendulum-v1`` (angular acceleration
    1.5 g sin θ + 3 u / (m l²)), with g = 9.81 and no speed clipping.
    obs = [cos θ, sin θ, θ̇] (θ = 0 upright); action u ∈ [-1, 1] → torque 2u;
    reward = -(θ² + 0.1 θ̇² + 0.001 torque²) with θ wrapped to [-π, π], taken on the state the
    step reaches (Gymnasium scores the state the step starts from, so returns are shifted by a
    step and not strictly comparable);
    start θ ~ U(-π, π), θ̇ ~ U(-1, 1); dt = 0.05 s (2 × 0.025 s); 200 steps; never terminates.
    A random policy scores about -1200 per episode; a good one about -150 to -200.

``cartpole``
    Balance a pole (1 m, 0.1 kg) on a cart (1 kg) that a motor pushes along a rail
    (force 10u N, u ∈ [-1, 1]). obs = [x, cos θ, sin θ, ẋ, θ̇].
    reward = 1 for every step (0 on the failing step); terminates when |θ| > 0.2 rad or |x| > 2.4 m (as Gymnasium's
    ``InvertedPendulum``); start: all coordinates ~ U(-0.05, 0.05); dt = 0.02 s; 500 steps.
    Episode return is the number of steps balanced (at most 500).

``cartpole_swingup``
    Same cart-pole, the pole starting hanging down (θ = π + U(-0.05, 0.05)).
    reward = (1 + cos θ)/2 - 0.01 x² - 0.001 u²; terminates only when |x| > 2.4 m;
    1000 steps.

``inverted_pendulum``
    brax's ``inverted_pendulum`` task definition on brax's own MJCF (``envs/assets/
    inverted_pendulum.xml`` of the installed brax package: cart on a ±1 m rail, motor gear 100,
    ctrlrange ±3, damping 1, timestep 0.02 s), so that our trainers on either physics backend
    can be compared with brax's trainers on the same task (``benchmarks/ppo_vs_brax.py
    --backend native``). obs = [x, θ, ẋ, θ̇]; action u ∈ [-1, 1] → ctrl 3u; reward 1 on every
    step (the failing one included, as brax); terminates when |θ| > 0.2 rad; start: qpos0 and
    zero velocities plus U(-0.01, 0.01) noise; dt = 0.04 s (2 × 0.02 s); 1000 steps.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco

from envs import register
from envs.base import Task

_PENDULUM_XML = """
<mujoco model="pendulum">
  <option timestep="0.025" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="pole">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.0"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 1" size="0.02" mass="1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" gear="2" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""

_CARTPOLE_XML = """
<mujoco model="cartpole">
  <option timestep="0.01" gravity="0 0 -9.81"/>
  <worldbody>
    <geom name="rail" type="box" pos="0 0 -0.1" size="2.4 0.02 0.02" contype="0" conaffinity="0"/>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0"/>
      <geom name="cart" type="box" size="0.2 0.15 0.1" mass="1" contype="0" conaffinity="0"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 1" size="0.045" mass="0.1"
              contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="slider" gear="10" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


def _wrap_angle(theta):
    return jnp.arctan2(jnp.sin(theta), jnp.cos(theta))


@dataclasses.dataclass(frozen=True)
class Pendulum(Task):
    """Pendulum swing-up (see module docstring)."""

    frame_skip: int = 2
    episode_length: int = 200
    max_torque: float = 2.0

    def model(self):
        m = mujoco.MjModel.from_xml_string(_PENDULUM_XML)
        m.actuator_gear[0, 0] = self.max_torque
        return m

    def initial_state(self, key, model):
        k1, k2 = jax.random.split(key)
        qpos = jax.random.uniform(k1, (1,), minval=-jnp.pi, maxval=jnp.pi)
        qvel = jax.random.uniform(k2, (1,), minval=-1.0, maxval=1.0)
        return qpos, qvel

    def observation(self, phys):
        theta = phys.qpos[0]
        return jnp.stack([jnp.cos(theta), jnp.sin(theta), phys.qvel[0]])

    def reward(self, prev, phys, dt):
        theta = _wrap_angle(phys.qpos[0])
        torque = self.max_torque * phys.ctrl[0]
        cost = theta**2 + 0.1 * phys.qvel[0] ** 2 + 0.001 * torque**2
        return -cost, jnp.zeros(()), {"angle_cost": theta**2}


@dataclasses.dataclass(frozen=True)
class Cartpole(Task):
    """Cart-pole balance (``swingup=False``) or swing-up (see module docstring)."""

    frame_skip: int = 2
    episode_length: int = 500
    swingup: bool = False
    reset_noise_scale: float = 0.05

    def model(self):
        return mujoco.MjModel.from_xml_string(_CARTPOLE_XML)

    def initial_state(self, key, model):
        k1, k2 = jax.random.split(key)
        s = self.reset_noise_scale
        qpos = jax.random.uniform(k1, (2,), minval=-s, maxval=s)
        if self.swingup:
            qpos = qpos.at[1].add(jnp.pi)
        qvel = jax.random.uniform(k2, (2,), minval=-s, maxval=s)
        return qpos, qvel

    def observation(self, phys):
        x, theta = phys.qpos[0], phys.qpos[1]
        return jnp.stack([x, jnp.cos(theta), jnp.sin(theta), phys.qvel[0], phys.qvel[1]])

    def reward(self, prev, phys, dt):
        x = phys.qpos[0]
        theta = _wrap_angle(phys.qpos[1])
        off_track = jnp.abs(x) > 2.4
        if self.swingup:
            upright = (1.0 + jnp.cos(theta)) / 2.0
            reward = upright - 0.01 * x**2 - 0.001 * phys.ctrl[0] ** 2
            terminated = off_track
        else:
            upright = jnp.cos(theta)
            terminated = off_track | (jnp.abs(theta) > 0.2)
            reward = 1.0 - terminated.astype(jnp.float32)  # as Gymnasium: 0 on the failing step
        return reward, terminated.astype(jnp.float32), {"upright": upright}


@dataclasses.dataclass(frozen=True)
class CartpoleSwingup(Cartpole):
    """Cart-pole swing-up (see module docstring)."""

    episode_length: int = 1000
    swingup: bool = True


@dataclasses.dataclass(frozen=True)
class InvertedPendulum(Task):
    """brax's inverted_pendulum definition on brax's MJCF (see module docstring)."""

    frame_skip: int = 2
    episode_length: int = 1000
    reset_noise_scale: float = 0.01

    def model(self):
        from envs.locomotion import brax_asset

        return mujoco.MjModel.from_xml_path(brax_asset("inverted_pendulum.xml"))

    def initial_state(self, key, model):
        k1, k2 = jax.random.split(key)
        s = self.reset_noise_scale
        qpos = jnp.asarray(model.qpos0, jnp.float32) + jax.random.uniform(k1, (model.nq,), minval=-s, maxval=s)
        qvel = jax.random.uniform(k2, (model.nv,), minval=-s, maxval=s)
        return qpos, qvel

    def observation(self, phys):
        return jnp.concatenate([phys.qpos, phys.qvel])

    def reward(self, prev, phys, dt):
        terminated = (jnp.abs(phys.qpos[1]) > 0.2).astype(jnp.float32)
        return jnp.ones(()), terminated, {}


register("pendulum", Pendulum)
register("inverted_pendulum", InvertedPendulum)
register("cartpole", Cartpole)
register("cartpole_swingup", CartpoleSwingup)
