"""The MuJoCo locomotion suite: Gymnasium's ``*-v5`` task definitions on brax's MJCF models.

Observations, rewards, healthy/termination rules, reset noise, frame skip and episode length
(1000 steps, a truncation added by :class:`envs.base.TimeLimit`) follow Gymnasium's MuJoCo
**v5** environments, with their default weights and ranges as overridable dataclass fields
(``envs.make("hopper", ctrl_cost_weight=0.01)``). The models are loaded from the installed
``brax`` package's ``envs/assets`` (no XML is copied here) and edited with ``mujoco.MjSpec``
only where a task needs it (a sensor, a joint reference). As the env contract requires, every
observation, reward and termination reads only ``qpos``, ``qvel``, ``ctrl`` and ``sensordata``
(plus model constants read once in Python), so the tasks run on any physics backend.

Common to all five: actions in [-1, 1] are mapped linearly onto each actuator's ctrlrange and
the control cost is taken on the applied ``ctrl`` (all ctrlranges here are [-1, 1] except the
humanoid's [-0.4, 0.4], where Gymnasium also charges ``data.ctrl``), so the costs equal
Gymnasium's for in-range actions. ``x_velocity`` is (x after − x before) / dt over one env
step. As in v5, the healthy reward is paid only on healthy steps, also when
``terminate_when_unhealthy=False``, and ``terminated`` is 1 exactly when the state is unhealthy
and ``terminate_when_unhealthy`` is on. "U(-s, s)" is uniform noise, "s·N(0, 1)" Gaussian noise,
both added to ``qpos0`` (the model's reference pose) and to zero velocities.

What brax's MJCF changes against Gymnasium's XML (read from both files and their compiled
models; the masses, inertias, joints, armature, damping, gears, ctrlranges and timesteps are
the same): (1) the semi-implicit Euler integrator instead of RK4 (hopper, walker2d, ant,
humanoid; half_cheetah uses Euler in both); (2) the constraint solver runs 4 iterations
(humanoid: 8, Newton) instead of Gymnasium's 100 (humanoid: 50 of PGS, a solver MJX lacks);
(3) far fewer geoms collide: brax switches collisions off (contype/conaffinity 0) for most body
geoms, so only the listed geoms touch the floor and no body touches another, whereas in
Gymnasium every body geom collides with the floor (hopper and humanoid also with each other);
(4) the per-task differences named below. Brax's ``<custom>`` numerics (constraint
stiffnesses, ``solver_maxls``, ...) drive only brax's own non-MJX pipelines and are ignored here.

``hopper`` (Hopper-v5) — obs (11) = [qpos[1:6], clip(qvel[0:6], -10, 10)]: torso height z,
torso angle, thigh/leg/foot angles, then the six velocities (x, z, angle, three joints).
reward = forward_reward_weight·x_velocity + healthy_reward·healthy − ctrl_cost_weight·Σctrl²
(1, 1, 1e-3), x = qpos[0]. Healthy: healthy_z_range[0] < z < healthy_z_range[1] (0.7, ∞),
healthy_angle_range[0] < qpos[2] < healthy_angle_range[1] (±0.2), and every entry of
[qpos[2:], qvel] strictly inside healthy_state_range (±100). Reset: qpos0 + U(-s, s),
qvel U(-s, s), s = reset_noise_scale = 5e-3. dt = 4 × 0.002 s = 0.008 s. Model: brax dropped the
``ref="1.25"`` of the ``rootz`` slide joint; it is restored here, so qpos[1] is the torso
height (1.25 at rest) as in Gymnasium. Only the foot geom collides, with the floor only
(Gymnasium: all four geoms, with the floor and with each other).

``halfcheetah`` (HalfCheetah-v5) — obs (17) = [qpos[1:9], qvel[0:9]] (rootz, rooty, six joint
angles; then all nine velocities), unclipped. reward = forward_reward_weight·x_velocity −
ctrl_cost_weight·Σctrl² (1, 0.1). Never terminates. Reset: qpos0 + U(-s, s), qvel s·N(0, 1),
s = 0.1. dt = 5 × 0.01 s = 0.05 s. Model: the torso capsule and both shins do not collide
(Gymnasium: every body geom collides with the floor); 4 solver iterations instead of 100.

``walker2d`` (Walker2d-v5) — obs (17) = [qpos[1:9], clip(qvel[0:9], -10, 10)]: torso height,
torso angle, right thigh/leg/foot, left thigh/leg/foot angles, then the nine velocities.
reward = forward_reward_weight·x_velocity + healthy_reward·healthy − ctrl_cost_weight·Σctrl²
(1, 1, 1e-3). Healthy: 0.8 < z < 2.0 (healthy_z_range) and -1 < qpos[2] < 1
(healthy_angle_range). Reset: qpos0 + U(-s, s), qvel U(-s, s), s = 5e-3. dt = 4 × 0.002 s =
0.008 s. Model: ``rootz`` ref restored as for the hopper. Brax keeps the v4 friction of the right
foot (0.9, the left foot 1.9), whereas v5 gives both feet 1.9; only the torso and the two feet
collide with the floor (Gymnasium: all seven body geoms).

``ant`` (Ant-v5 with ``include_cfrc_ext_in_observation=False``) — obs (27) = [qpos[2:15],
qvel[0:14]]: torso z, torso quaternion (w, x, y, z), the eight joint angles in qpos order
(hip_1, ankle_1, ..., hip_4, ankle_4; the actuators come in the order hip_4, ankle_4, hip_1,
...), then the 6 free-joint and 8 joint velocities. reward = forward_reward_weight·x_velocity
+ healthy_reward·healthy − ctrl_cost_weight·Σctrl² (1, 1, 0.5), where x is the torso body's
position ``xpos`` as Gymnasium reads it after ``mj_step``, i.e. from the kinematics of the last
physics substep (it lags qpos by one substep); a ``framepos`` sensor on the torso body supplies
exactly that. Healthy: all of [qpos, qvel] finite and 0.2 ≤ z = qpos[2] ≤ 1.0 (healthy_z_range,
closed as in v5). Reset: qpos0 + U(-s, s) (on every coordinate, the quaternion included, as
Gymnasium), qvel s·N(0, 1), s = 0.1; the torso starts at z = 0.75. dt = 5 × 0.01 s = 0.05 s.
Deliberately left out: Gymnasium's contact cost (contact_cost_weight 5e-4 × Σ clip(cfrc_ext,
-1, 1)²) and the 78 cfrc_ext observations, because external contact forces are no
backend-neutral quantity. Model: brax adds four massless foot spheres (radius 0.08) at the leg
tips, and only they collide with the floor (Gymnasium: every geom, with margin 0.01, which brax
drops); Euler, 4 solver iterations.

``humanoid`` (Humanoid-v5 with ``include_cinert_in_observation``,
``include_cvel_in_observation`` and ``include_cfrc_ext_in_observation`` all False) — obs (62) =
[qpos[2:24] (22: torso z, quaternion, 17 joint angles), qvel[0:23] (23), qfrc_actuator[6:23]
(17)], where the actuator generalized forces are rebuilt from the applied ctrl as
gear × ctrl on each actuator's joint DOF (``actuator_trnid``, ``actuator_gear``); this equals
MuJoCo's ``qfrc_actuator`` for these plain motors, which have no force limits. reward =
forward_reward_weight·x_velocity + healthy_reward·healthy − ctrl_cost_weight·Σctrl²
(1.25, 5, 0.1), x being the x of the whole-body centre of mass (Gymnasium's ``mass_center``,
mass-weighted ``xipos``, also from the last substep's kinematics), read from a ``subtreecom``
sensor on the torso, the root of every massive body. Healthy: 1.0 < qpos[2] < 2.0. Reset:
qpos0 + U(-s, s), qvel U(-s, s), s = 1e-2. dt = 5 × 0.003 s = 0.015 s. Deliberately left out:
the contact cost (5e-7 × Σcfrc_ext², clipped at 10) and the cinert (130), cvel (78) and
cfrc_ext (78) observations, none of which a backend-neutral source gives (Gymnasium's default
observation has 348 entries). Model: only the two feet collide, with the floor only (Gymnasium:
every geom, with the floor and with each other, frictionless condim 1 between bodies, margin
0.001); Newton with 8 iterations instead of PGS with 50; Euler instead of RK4; brax drops the
two fixed hip-knee tendons, which carry no stiffness, damping or limit and so never act on the
dynamics.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import os
import warnings
from typing import Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import register
from envs.base import Task

_INF = float("inf")


def brax_asset(filename: str) -> str:
    """Path of an MJCF file in the installed brax package's ``envs/assets`` (brax not imported)."""
    spec = importlib.util.find_spec("brax")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("the locomotion tasks load their MJCF models from the brax package")
    path = os.path.join(list(spec.submodule_search_locations)[0], "envs", "assets", filename)
    if not os.path.exists(path):
        raise FileNotFoundError(f"brax asset {filename!r} not found at {path}")
    return path


def _compile(spec: mujoco.MjSpec) -> mujoco.MjModel:
    with warnings.catch_warnings():
        # brax's half_cheetah.xml uses <compiler settotalmass>, deprecated but still applied
        warnings.filterwarnings("ignore", message=".*settotalmass.*")
        return spec.compile()


def _restore_rootz_ref(spec: mujoco.MjSpec) -> None:
    """Makes qpos[1] the torso height, as Gymnasium's ``ref`` on the ``rootz`` slide does.

    Brax moved the slide to the torso origin and dropped its ``ref``, so its qpos[1] is the
    height *above the start*. A slide's reference position only shifts the coordinate: with
    ``ref`` equal to the torso's start height the physics is unchanged and qpos[1] = z.
    """
    spec.joint("rootz").ref = float(spec.body("torso").pos[2])


def _open(x, bounds) -> jax.Array:
    lo, hi = bounds
    return (lo < x) & (x < hi)


def _closed(x, bounds) -> jax.Array:
    lo, hi = bounds
    return (lo <= x) & (x <= hi)


def _uniform(key, shape, scale):
    return jax.random.uniform(key, shape, jnp.float32, minval=-scale, maxval=scale)


def _ctrl_cost(weight: float, ctrl: jax.Array) -> jax.Array:
    return weight * jnp.sum(jnp.square(ctrl))


def _f32(tree):
    return {k: jnp.asarray(v, jnp.float32) for k, v in tree.items()}


@dataclasses.dataclass(frozen=True)
class _Planar(Task):
    """Shared part of the planar runners (root joints x, z, pitch; x = qpos[0])."""

    forward_reward_weight: float = 1.0
    ctrl_cost_weight: float = 1e-3
    reset_noise_scale: float = 5e-3
    exclude_current_positions_from_observation: bool = True

    _xml = ""  # brax asset file (class constants, not dataclass fields: no annotation)
    _velocity_clip = None  # Gymnasium clips the observed qvel of hopper and walker2d to ±10

    def model(self) -> mujoco.MjModel:
        spec = self._spec()
        self._edit(spec)
        return _compile(spec)

    def _spec(self) -> mujoco.MjSpec:
        """The MJCF to edit: brax's asset (tests/test_gymnasium.py loads Gymnasium's instead)."""
        return mujoco.MjSpec.from_file(brax_asset(self._xml))

    def _edit(self, spec: mujoco.MjSpec) -> None:
        pass

    def initial_state(self, key, model) -> Tuple[jax.Array, jax.Array]:
        kq, kv = jax.random.split(key)
        qpos = jnp.asarray(model.qpos0, jnp.float32) + _uniform(kq, (model.nq,), self.reset_noise_scale)
        return qpos, self._qvel_noise(kv, model.nv)

    def _qvel_noise(self, key, nv):
        return _uniform(key, (nv,), self.reset_noise_scale)

    def observation(self, phys) -> jax.Array:
        qpos = phys.qpos[1:] if self.exclude_current_positions_from_observation else phys.qpos
        qvel = phys.qvel
        if self._velocity_clip is not None:
            qvel = jnp.clip(qvel, -self._velocity_clip, self._velocity_clip)
        return jnp.concatenate([qpos, qvel])

    def _run_terms(self, prev, phys, dt):
        x_velocity = (phys.qpos[0] - prev.qpos[0]) / dt
        forward = self.forward_reward_weight * x_velocity
        ctrl_cost = _ctrl_cost(self.ctrl_cost_weight, phys.ctrl)
        metrics = {
            "reward_forward": forward,
            "reward_ctrl": -ctrl_cost,
            "x_position": phys.qpos[0],
            "x_velocity": x_velocity,
        }
        return forward - ctrl_cost, metrics

    def reward(self, prev, phys, dt):
        reward, metrics = self._run_terms(prev, phys, dt)
        return reward, jnp.zeros((), jnp.float32), _f32(metrics)


@dataclasses.dataclass(frozen=True)
class _HealthyPlanar(_Planar):
    """A planar runner that must stay upright: healthy bonus and termination when unhealthy."""

    healthy_reward: float = 1.0
    terminate_when_unhealthy: bool = True

    def _healthy(self, phys) -> jax.Array:
        raise NotImplementedError

    def reward(self, prev, phys, dt):
        reward, metrics = self._run_terms(prev, phys, dt)
        healthy = self._healthy(phys)
        survive = self.healthy_reward * healthy  # v5: paid only while healthy
        terminated = (~healthy) & bool(self.terminate_when_unhealthy)
        metrics["reward_survive"] = survive
        return reward + survive, terminated.astype(jnp.float32), _f32(metrics)


@dataclasses.dataclass(frozen=True)
class Hopper(_HealthyPlanar):
    """Hopper-v5: a one-legged hopper hops forward (see the module docstring)."""

    frame_skip: int = 4
    episode_length: int = 1000
    healthy_state_range: Tuple[float, float] = (-100.0, 100.0)
    healthy_z_range: Tuple[float, float] = (0.7, _INF)
    healthy_angle_range: Tuple[float, float] = (-0.2, 0.2)

    _xml = "hopper.xml"
    _velocity_clip = 10.0

    def _edit(self, spec):
        _restore_rootz_ref(spec)

    def _healthy(self, phys):
        state = jnp.concatenate([phys.qpos[2:], phys.qvel])
        return (
            jnp.all(_open(state, self.healthy_state_range))
            & _open(phys.qpos[1], self.healthy_z_range)
            & _open(phys.qpos[2], self.healthy_angle_range)
        )


@dataclasses.dataclass(frozen=True)
class HalfCheetah(_Planar):
    """HalfCheetah-v5: a planar cheetah runs forward, never terminates (see the module docstring)."""

    frame_skip: int = 5
    episode_length: int = 1000
    ctrl_cost_weight: float = 0.1
    reset_noise_scale: float = 0.1

    _xml = "half_cheetah.xml"

    def _qvel_noise(self, key, nv):
        return self.reset_noise_scale * jax.random.normal(key, (nv,), jnp.float32)


@dataclasses.dataclass(frozen=True)
class Walker2d(_HealthyPlanar):
    """Walker2d-v5: a planar biped walks forward (see the module docstring)."""

    frame_skip: int = 4
    episode_length: int = 1000
    healthy_z_range: Tuple[float, float] = (0.8, 2.0)
    healthy_angle_range: Tuple[float, float] = (-1.0, 1.0)

    _xml = "walker2d.xml"
    _velocity_clip = 10.0

    def _edit(self, spec):
        _restore_rootz_ref(spec)

    def _healthy(self, phys):
        return _open(phys.qpos[1], self.healthy_z_range) & _open(phys.qpos[2], self.healthy_angle_range)


@dataclasses.dataclass(frozen=True)
class _FreeBody(Task):
    """Shared part of the 3-D runners (free root joint, x/y from a position sensor).

    Subclasses define the fields forward_reward_weight, ctrl_cost_weight, healthy_reward,
    terminate_when_unhealthy, healthy_z_range and reset_noise_scale, and ``_healthy``.
    """

    exclude_current_positions_from_observation: bool = True

    _xml = ""
    _sensor_type = mujoco.mjtSensor.mjSENS_FRAMEPOS
    _sensor_objtype = mujoco.mjtObj.mjOBJ_XBODY
    _sensor_name = "torso_position"

    def model(self) -> mujoco.MjModel:
        spec = self._spec()
        spec.add_sensor(
            name=self._sensor_name,
            type=self._sensor_type,
            objtype=self._sensor_objtype,
            objname="torso",
        )
        return _compile(spec)

    def _spec(self) -> mujoco.MjSpec:
        """The MJCF to edit: brax's asset (tests/test_gymnasium.py loads Gymnasium's instead)."""
        return mujoco.MjSpec.from_file(brax_asset(self._xml))

    @functools.cached_property
    def _position_adr(self) -> int:
        # a plain Python int, read once from the compiled model (cached_property bypasses the
        # frozen dataclass's __setattr__ and is no dataclass field)
        m = self.model()
        return int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, self._sensor_name)])

    def _xy(self, phys) -> jax.Array:
        return phys.sensordata[self._position_adr : self._position_adr + 2]

    def _positions(self, phys) -> jax.Array:
        return phys.qpos[2:] if self.exclude_current_positions_from_observation else phys.qpos

    def reward(self, prev, phys, dt):
        xy_velocity = (self._xy(phys) - self._xy(prev)) / dt
        x_velocity = xy_velocity[0]
        forward = self.forward_reward_weight * x_velocity
        ctrl_cost = _ctrl_cost(self.ctrl_cost_weight, phys.ctrl)
        healthy = self._healthy(phys)
        survive = self.healthy_reward * healthy
        terminated = (~healthy) & bool(self.terminate_when_unhealthy)
        metrics = {
            "reward_forward": forward,
            "reward_ctrl": -ctrl_cost,
            "reward_survive": survive,
            "x_position": phys.qpos[0],
            "y_position": phys.qpos[1],
            "x_velocity": x_velocity,
            "y_velocity": xy_velocity[1],
        }
        reward = forward + survive - ctrl_cost
        return reward, terminated.astype(jnp.float32), _f32(metrics)


@dataclasses.dataclass(frozen=True)
class Ant(_FreeBody):
    """Ant-v5 without contact forces: a quadruped runs forward (see the module docstring)."""

    frame_skip: int = 5
    episode_length: int = 1000
    forward_reward_weight: float = 1.0
    ctrl_cost_weight: float = 0.5
    healthy_reward: float = 1.0
    terminate_when_unhealthy: bool = True
    healthy_z_range: Tuple[float, float] = (0.2, 1.0)
    reset_noise_scale: float = 0.1

    _xml = "ant.xml"

    def initial_state(self, key, model):
        kq, kv = jax.random.split(key)
        s = self.reset_noise_scale
        qpos = jnp.asarray(model.qpos0, jnp.float32) + _uniform(kq, (model.nq,), s)
        qvel = s * jax.random.normal(kv, (model.nv,), jnp.float32)
        return qpos, qvel

    def observation(self, phys):
        return jnp.concatenate([self._positions(phys), phys.qvel])

    def _healthy(self, phys):
        finite = jnp.all(jnp.isfinite(phys.qpos)) & jnp.all(jnp.isfinite(phys.qvel))
        return finite & _closed(phys.qpos[2], self.healthy_z_range)


@dataclasses.dataclass(frozen=True)
class Humanoid(_FreeBody):
    """Humanoid-v5 without cinert/cvel/contact terms: a biped runs forward (see the module docstring)."""

    frame_skip: int = 5
    episode_length: int = 1000
    forward_reward_weight: float = 1.25
    ctrl_cost_weight: float = 0.1
    healthy_reward: float = 5.0
    terminate_when_unhealthy: bool = True
    healthy_z_range: Tuple[float, float] = (1.0, 2.0)
    reset_noise_scale: float = 1e-2

    _xml = "humanoid.xml"
    _sensor_type = mujoco.mjtSensor.mjSENS_SUBTREECOM
    _sensor_objtype = mujoco.mjtObj.mjOBJ_BODY
    _sensor_name = "torso_subtreecom"

    @functools.cached_property
    def _actuator_dofs(self) -> Tuple[np.ndarray, np.ndarray, int]:
        """(DOF index, gear) of each actuator, and nv: the static map ctrl -> qfrc_actuator."""
        m = self.model()
        if not np.all(m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT):
            raise ValueError("humanoid: every actuator must drive a joint")
        if np.any(m.actuator_forcelimited) or np.any(m.jnt_actfrclimited):
            raise ValueError("humanoid: force limits would make qfrc_actuator differ from gear*ctrl")
        dofs = m.jnt_dofadr[m.actuator_trnid[:, 0]].astype(np.int32)
        gear = m.actuator_gear[:, 0].astype(np.float32)
        return dofs, gear, int(m.nv)

    def actuator_forces(self, phys) -> jax.Array:
        """MuJoCo's ``qfrc_actuator`` [nv] rebuilt from ``phys.ctrl`` (motors: gear × ctrl)."""
        dofs, gear, nv = self._actuator_dofs
        return jnp.zeros((nv,), jnp.float32).at[dofs].add(gear * phys.ctrl)

    def initial_state(self, key, model):
        kq, kv = jax.random.split(key)
        s = self.reset_noise_scale
        qpos = jnp.asarray(model.qpos0, jnp.float32) + _uniform(kq, (model.nq,), s)
        return qpos, _uniform(kv, (model.nv,), s)

    def observation(self, phys):
        return jnp.concatenate([self._positions(phys), phys.qvel, self.actuator_forces(phys)[6:]])

    def _healthy(self, phys):
        return _open(phys.qpos[2], self.healthy_z_range)


register("hopper", Hopper)
register("halfcheetah", HalfCheetah)
register("walker2d", Walker2d)
register("ant", Ant)
register("humanoid", Humanoid)
