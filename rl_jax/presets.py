"""Named configurations: ``(static config, traced hyperparameters)`` per algorithm.

SAC
  ``classic``  1 env, one gradient update per env step, batch 256, Adam lr 3e-4, buffer 1M,
               τ 0.005, γ 0.99, 256×256 ReLU networks, 5,000 random warm-up steps, learned α
               with target entropy −|A| (Haarnoja et al. 2018, as CleanRL and SB3 run it).
  ``parallel`` 128 envs, 8 updates of batch 512 per env-batch step, lr 1e-3, buffer 2^20,
               8,192 warm-up steps, normalised observations (MuJoCo Playground's SAC for MJX).
  ``quick``    4 envs, 2 updates of batch 256 per step, 128×128, lr 1e-3, τ 0.01: small tasks
               on CPU.

PPO
  ``classic``  the lecture's (and the PPO paper's MuJoCo) loop: 1 env, 2048 env steps per
               batch, 10 epochs of 32 minibatches (64 samples each), ε = 0.2, γ = 0.99,
               λ = 0.95, Adam lr 3e-4, 64×64 tanh networks, global grad-norm clip 0.5.
  ``parallel`` thousands of envs with short unrolls, as brax and MuJoCo Playground configure PPO
               for MJX: 2048 envs × 32 steps (65,536 env steps per batch), 4 epochs of 32
               minibatches, lr 3e-4, γ 0.97, entropy bonus 1e-2, rewards scaled ×10,
               4×32 policy and 5×256 value networks (silu), as brax's published Ant config.
  ``quick``    a small batch for fast CPU runs of the small tasks (the README's main job):
               32 envs × 64 steps, 4 epochs of 4 minibatches, lr 1e-3.

Per task (:data:`TASKS`), a regime may be tuned: the same name on that task starts from the
regime above and changes the fields its entry lists, and it carries its budget of env steps and
what its runs reached. Without a preset, a run takes its task's preset for the machine it runs on
(:func:`default_name`): ``parallel`` on an accelerator; on a CPU, ``classic`` where the task has
a ``classic`` entry for the algorithm, else ``quick``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Mapping, Optional, Tuple

from rl_jax import ppo, sac

PPO_PRESETS: Dict[str, Tuple[ppo.PPOConfig, ppo.PPOHyperparams]] = {
    "classic": (
        ppo.PPOConfig(num_envs=1, rollout_length=2048, num_epochs=10, num_minibatches=32,
                      policy_hidden=(64, 64), value_hidden=(64, 64), activation="tanh"),
        ppo.PPOHyperparams(learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, clip_eps=0.2,
                           ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5),
    ),
    "parallel": (
        ppo.PPOConfig(num_envs=2048, rollout_length=32, num_epochs=4, num_minibatches=32,
                      policy_hidden=(32, 32, 32, 32), value_hidden=(256, 256, 256, 256, 256),
                      activation="silu"),
        ppo.PPOHyperparams(learning_rate=3e-4, gamma=0.97, gae_lambda=0.95, clip_eps=0.3,
                           ent_coef=1e-2, vf_coef=0.5, max_grad_norm=1.0, reward_scale=10.0),
    ),
    "quick": (
        ppo.PPOConfig(num_envs=32, rollout_length=64, num_epochs=4, num_minibatches=4,
                      policy_hidden=(64, 64), value_hidden=(64, 64), activation="tanh"),
        ppo.PPOHyperparams(learning_rate=1e-3, gamma=0.99, gae_lambda=0.95, clip_eps=0.2,
                           ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5),
    ),
}

SAC_PRESETS: Dict[str, Tuple[sac.SACConfig, sac.SACHyperparams]] = {
    "classic": (
        sac.SACConfig(num_envs=1, steps_per_iteration=1, updates_per_iteration=1, batch_size=256,
                      buffer_capacity=1_000_000, warmup_steps=5_000, actor_hidden=(256, 256),
                      critic_hidden=(256, 256)),
        sac.SACHyperparams(learning_rate=3e-4, alpha_learning_rate=3e-4, gamma=0.99, tau=0.005),
    ),
    "parallel": (
        sac.SACConfig(num_envs=128, steps_per_iteration=1, updates_per_iteration=8, batch_size=512,
                      buffer_capacity=1_048_576, warmup_steps=8_192, actor_hidden=(256, 256),
                      critic_hidden=(256, 256), normalize_observations=True),
        sac.SACHyperparams(learning_rate=1e-3, alpha_learning_rate=1e-3, gamma=0.99, tau=0.005),
    ),
    "quick": (
        sac.SACConfig(num_envs=4, steps_per_iteration=1, updates_per_iteration=2, batch_size=256,
                      buffer_capacity=100_000, warmup_steps=1_000, actor_hidden=(128, 128),
                      critic_hidden=(128, 128)),
        sac.SACHyperparams(learning_rate=1e-3, alpha_learning_rate=1e-3, gamma=0.99, tau=0.01),
    ),
}

PRESETS = {"ppo": PPO_PRESETS, "sac": SAC_PRESETS}


# a regime's env steps when neither the task's entry nor the run gives any
BUDGETS = {"ppo": {"quick": 200_000, "classic": 1_000_000, "parallel": 10_000_000},
           "sac": {"quick": 200_000, "classic": 1_000_000, "parallel": 1_000_000}}


@dataclasses.dataclass(frozen=True)
class Reached:
    """What a task preset's runs reached (the deterministic evaluation of each seed's final
    policy), and where the figure is recorded."""

    iqm: float
    mean: float
    std: float
    seeds: int
    env_steps: int
    machine: str
    source: str  # the results file in the repository that holds the per-seed figures

    def line(self) -> str:
        return (f"IQM {self.iqm:.0f}, {self.mean:.0f} ± {self.std:.0f} over {self.seeds} seeds at "
                f"{self.env_steps:,} env steps (deterministic evaluation; {self.machine}; {self.source})")


@dataclasses.dataclass(frozen=True)
class TaskPreset:
    """A regime tuned for one task: the regime's fields it changes and the budget it is tuned for."""

    changes: Mapping[str, Any] = dataclasses.field(default_factory=dict)  # config or hyperparameter fields
    num_timesteps: Optional[int] = None  # None: the regime's (BUDGETS)
    reached: Optional[Reached] = None
    held_to: Optional[str] = None  # the reference figure, e.g. the SB3 zoo's at 1M env steps
    # where the changes come from: a sweep's report folder that chose them, a benchmarks/returns.py
    # results file whose seeds trained them as overrides, or "published: <source>"
    evidence: Optional[str] = None
    # the physics backend the entry was measured on, which a run of it takes where none is asked
    # for (or "auto"); None: auto (native on a CPU, MJX on an accelerator)
    backend: Optional[str] = None


_H200 = "NVIDIA H200, MJX"
_H100 = "NVIDIA H100, MJX"
_CPU = "2-core CPU, native MuJoCo"
_PPO_QUICK = "benchmarks/results/cpu/returns_ppo_quick.json"
_PPO_QUICK_INVERTED_PENDULUM = "benchmarks/results/cpu/returns_ppo_quick_inverted_pendulum.json"
_SAC_QUICK_INVERTED_PENDULUM = "benchmarks/results/cpu/returns_sac_quick_inverted_pendulum_30k.json"
_PPO_QUICK_CARTPOLE_SWINGUP = "benchmarks/results/cpu/returns_ppo_quick_cartpole_swingup_2M_linear.json"
_SAC_QUICK_CARTPOLES = "benchmarks/results/cpu/returns_sac_quick_cartpoles.json"
_PPO_CLASSIC_HALFCHEETAH = "benchmarks/results/cpu/returns_ppo_classic_halfcheetah.json"
_PPO_CLASSIC_TIANSHOU = "benchmarks/results/cpu/returns_ppo_classic_tianshou.json"
_PPO_CLASSIC_LOGSTD1 = "benchmarks/results/cpu/returns_ppo_classic_tianshou_logstd1.json"
_PPO_CLASSIC_HUMANOID = "benchmarks/results/cpu/returns_ppo_classic_humanoid.json"
_TIANSHOU = "published: Tianshou's MuJoCo PPO (examples/mujoco/mujoco_ppo.py)"
_SAC_CLASSIC = "benchmarks/results/cpu/returns_sac_classic.json"
_SAC_CLASSIC_HALFCHEETAH = "benchmarks/results/cpu/returns_sac_classic_halfcheetah.json"
_SAC_CLASSIC_WALKER2D = "benchmarks/results/cpu/returns_sac_classic_walker2d.json"
_SAC_CLASSIC_ANT = "benchmarks/results/cpu/returns_sac_classic_ant.json"
_PPO_PARALLEL_6M = "benchmarks/results/gpu/returns_ppo_parallel_h100.json"
_PPO_PARALLEL_20M = "benchmarks/results/gpu/returns_ppo_parallel_h200.json"
_PPO_PARALLEL_ANT = "benchmarks/results/gpu/returns_ppo_parallel_ant_h100.json"
_PPO_PARALLEL_HALFCHEETAH = "benchmarks/results/gpu/returns_ppo_parallel_halfcheetah_h200.json"
_PPO_PARALLEL_HUMANOID = "benchmarks/results/gpu/returns_ppo_parallel_humanoid_h200.json"
_SAC_PARALLEL_HUMANOID = "benchmarks/results/gpu/returns_sac_parallel_humanoid_native_h200.json"
_SAC_PARALLEL_WALKER2D_ANT = "benchmarks/results/gpu/returns_sac_parallel_walker2d_ant_native_h200.json"
_SAC_PARALLEL_HALFCHEETAH_ANT = "benchmarks/results/gpu/returns_sac_parallel_halfcheetah_ant_native_upi32_h100.json"
_SAC_PARALLEL_HOPPER = "benchmarks/results/gpu/returns_sac_parallel_hopper_native_upi32_h200.json"
_H200_NATIVE = "NVIDIA H200 learner, native MuJoCo on the host's 16 cores"
_H100_NATIVE = "NVIDIA H100 learner, native MuJoCo on the host's 16 cores"


def _swept(task: str, changes: Mapping[str, Any], num_timesteps: int, reached: Reached, held_to: str,
           sweep: str = "") -> TaskPreset:
    """A ``parallel`` PPO entry: values that a sweep of ``experiments/specs/`` chose (2 seeds a
    configuration; by default ``tune_ppo_parallel_<task>``), run for
    ``num_timesteps``, showing what ``benchmarks/returns.py`` measured of them over 5 seeds at
    that budget."""
    return TaskPreset(changes=changes, num_timesteps=num_timesteps, reached=reached, held_to=held_to,
                      evidence=f"experiments/reports/tune/{sweep or f'tune_ppo_parallel_{task}'}")


# SAC `classic` at one update per 4 env steps (8 envs, 2 updates each): a quarter of the
# updates and of the time on a CPU
_SAC_QUARTER = {"num_envs": 8, "updates_per_iteration": 2}
# the same with learning rates (actor, critics, α) of 1e-3, which make up for the fewer updates
_SAC_QUARTER_FAST = {**_SAC_QUARTER, "learning_rate": 1e-3, "alpha_learning_rate": 1e-3}


# humanoid's SAC `parallel` changes: twice the regime's updates (one per 8 env steps) and layer
# norm in the critics
_SAC_HUMANOID_SHAPE = {"updates_per_iteration": 16, "critic_layer_norm": True}


def _sac_parallel(reached: Reached, held_to: str, changes: Optional[Mapping[str, Any]] = None,
                  num_timesteps: int = 1_000_000) -> TaskPreset:
    """A SAC ``parallel`` entry, on the native physics it was measured on (MuJoCo's C engine on
    the host steps the 128 envs, as it steps SAC's halfcheetah 7× faster than MJX on the GPU;
    benchmarks/NOTES.md): the regime as it is, or with ``changes``, which the results file of
    ``reached`` trained."""
    return TaskPreset(changes=changes or {}, num_timesteps=num_timesteps, reached=reached, held_to=held_to,
                      evidence=reached.source if changes else None, backend="native")


# humanoid's `parallel` values: γ and the reward scale from tune_ppo_parallel_humanoid, at brax's
# humanoid entropy bonus and epochs, from log σ -1 as halfcheetah
_HUMANOID_PARALLEL = {"gamma": 0.99, "ent_coef": 1e-3, "reward_scale": 0.1, "num_epochs": 8, "init_log_std": -1.0}
# the `parallel` regime's policy network and clipping, for an entry that starts from `classic`
_PARALLEL_NETWORKS = {"policy_hidden": PPO_PRESETS["parallel"][0].policy_hidden,
                      "activation": PPO_PRESETS["parallel"][0].activation,
                      "clip_eps": PPO_PRESETS["parallel"][1].clip_eps,
                      "max_grad_norm": PPO_PRESETS["parallel"][1].max_grad_norm}
_STANDING_STILL = "5000, what an episode pays a humanoid that stands still (5 a step)"
_SWUNG_UP = "about 950, what an episode pays a pole swung up at once and balanced (at most 1 a step)"

# Tianshou's published MuJoCo PPO (examples/mujoco/mujoco_ppo.py) where it differs from `classic`:
# 8 envs × 256 steps, log σ -0.5, advantages unnormalised, rewards scaled, vf 0.25, lr 3e-4 decaying
# linearly over its 3M-step run's 1500 iterations. The locomotion tasks' `classic` entries take it:
# the native backend steps 8 envs' physics as one batch, so a CPU run is several times shorter
# than with `classic`'s one env
TIANSHOU_PPO = {"num_envs": 8, "rollout_length": 256, "init_log_std": -0.5, "normalize_advantages": False,
                "normalize_rewards": True, "lr_schedule": "linear", "schedule_iterations": 1500, "vf_coef": 0.25}

# The task tables. A task not listed takes the regimes as they are.
TASKS: Dict[str, Dict[str, Dict[str, TaskPreset]]] = {
    "hopper": {
        "ppo": {
            "classic": TaskPreset(changes=TIANSHOU_PPO,
                                  reached=Reached(3586, 3194, 851, 5, 999_424, _CPU, _PPO_CLASSIC_TIANSHOU),
                                  held_to="SB3 zoo 2410 at 1M env steps", evidence=_TIANSHOU),
            "parallel": _swept("hopper", {"gamma": 0.995, "ent_coef": 1e-2, "reward_scale": 1.0}, 6_000_000,
                               Reached(3310, 3361, 146, 5, 5_963_776, _H100, _PPO_PARALLEL_6M),
                               "SB3 zoo 2410 at 1M env steps"),
        },
        "sac": {
            # a quarter of the updates keeps hopper's return; one per 8 env steps lost some
            # (docs/cli.md)
            "classic": TaskPreset(changes=_SAC_QUARTER,
                                  reached=Reached(2958, 2652, 899, 5, 1_000_000, _CPU, _SAC_CLASSIC),
                                  held_to="SB3 zoo 2326 at 1M env steps", evidence=_SAC_CLASSIC),
            # one update per 4 env steps (the regime's is one per 16), as hopper's `classic`
            # takes: the regime as it is reached 1855 at the same budget, humanoid's shape (one
            # per 8, critic layer norm) half of the regime at 500k (benchmarks/NOTES.md)
            "parallel": _sac_parallel(Reached(3299, 2972, 681, 5, 999_936, _H200_NATIVE, _SAC_PARALLEL_HOPPER),
                                      "SB3 zoo 2326 at 1M env steps", {"updates_per_iteration": 32}),
        },
    },
    "halfcheetah": {
        "ppo": {
            # 256×256 networks, as the SB3 zoo's HalfCheetah agent has, with a lower learning rate
            # to match: slower on a CPU than 64×64, for a higher return. A narrower initial policy
            # than Tianshou's (log σ -1 against -0.5) returns more, the zoo's -2 less than -1; the
            # zoo's ε 0.1 narrows the spread across seeds but lowers the IQM
            "classic": TaskPreset(changes={**TIANSHOU_PPO, "gamma": 0.995, "gae_lambda": 0.9,
                                           "policy_hidden": (256, 256), "value_hidden": (256, 256),
                                           "learning_rate": 1e-4, "init_log_std": -1.0},
                                  reached=Reached(6894, 6665, 1063, 5, 999_424, _CPU, _PPO_CLASSIC_HALFCHEETAH),
                                  held_to="SB3 zoo 5819 at 1M env steps",
                                  evidence="experiments/reports/tune/tune_ppo_classic_halfcheetah_round4"),
            # γ, the entropy bonus and the reward scale from tune_ppo_parallel_long_halfcheetah;
            # 20M: the return still rises past 6M, where γ 0.995's longer horizon pays. 8192 envs
            # × 8 steps keep the batch (65,536 env steps) and so the gradient steps; one H200 run
            # of each trained 205k env steps/s against 80k for 2048 × 32. Log σ -1 as on the CPU
            # (benchmarks/NOTES.md)
            "parallel": TaskPreset(changes={"gamma": 0.995, "ent_coef": 1e-3, "reward_scale": 1.0,
                                            "num_envs": 8192, "rollout_length": 8, "init_log_std": -1.0},
                                   num_timesteps=20_000_000,
                                   reached=Reached(6505, 6142, 1712, 5, 19_988_480, _H200, _PPO_PARALLEL_HALFCHEETAH),
                                   held_to="SB3 zoo 5819 at 1M env steps", evidence=_PPO_PARALLEL_HALFCHEETAH),
        },
        "sac": {
            # hopper's quarter of the updates, which at lr 3e-4 cost halfcheetah a fifth of its
            # return; the raised learning rates make up for the fewer updates
            "classic": TaskPreset(changes=_SAC_QUARTER_FAST,
                                  reached=Reached(10347, 10349, 639, 5, 1_000_000, _CPU, _SAC_CLASSIC_HALFCHEETAH),
                                  held_to="SB3 zoo 9535 at 1M env steps", evidence=_SAC_CLASSIC_HALFCHEETAH),
            # hopper's one update per 4 env steps: the regime as it is (one per 16) reached 9183
            # at the same budget, humanoid's shape 7 % less than the regime at 500k
            # (benchmarks/NOTES.md)
            "parallel": _sac_parallel(Reached(9803, 9705, 1134, 5, 999_936, _H100_NATIVE,
                                              _SAC_PARALLEL_HALFCHEETAH_ANT),
                                      "SB3 zoo 9535 at 1M env steps", {"updates_per_iteration": 32}),
        },
    },
    # walker2d and ant start from a narrower policy than Tianshou's (log σ -1 against -0.5), as
    # halfcheetah does: every seed rank of ant's return rose with it, walker2d's spread narrowed;
    # hopper's return fell, so hopper keeps -0.5
    "walker2d": {"ppo": {"classic": TaskPreset(changes={**TIANSHOU_PPO, "init_log_std": -1.0},
                                               reached=Reached(4820, 4837, 870, 5, 999_424, _CPU, _PPO_CLASSIC_LOGSTD1),
                                               held_to="SB3 zoo 3479 at 1M env steps", evidence=_PPO_CLASSIC_LOGSTD1),
                         # 20M: most seeds are still climbing at 6M, and one run does 20M in
                         # under 5 minutes on one GPU
                         "parallel": _swept("walker2d", {"gamma": 0.99, "ent_coef": 1e-3, "reward_scale": 1.0},
                                            20_000_000, Reached(5238, 5242, 625, 5, 19_988_480, _H200,
                                                                _PPO_PARALLEL_20M),
                                            "SB3 zoo 3479 at 1M env steps")},
                 # hopper's quarter of the updates at SAC's usual rates: walker2d, like hopper,
                 # ends an episode at a fall
                 "sac": {"classic": TaskPreset(changes=_SAC_QUARTER,
                                               reached=Reached(3362, 3310, 326, 5, 1_000_000, _CPU, _SAC_CLASSIC_WALKER2D),
                                               held_to="SB3 zoo 3863 at 1M env steps", evidence=_SAC_CLASSIC_WALKER2D),
                         # humanoid's shape: the regime as it is reached 2646 (benchmarks/NOTES.md)
                         "parallel": _sac_parallel(Reached(3951, 3871, 617, 5, 999_936, _H200_NATIVE,
                                                           _SAC_PARALLEL_WALKER2D_ANT),
                                                   "SB3 zoo 3863 at 1M env steps", _SAC_HUMANOID_SHAPE)}},
    "ant": {"ppo": {"classic": TaskPreset(changes={**TIANSHOU_PPO, "init_log_std": -1.0},
                                          reached=Reached(2111, 2108, 233, 5, 999_424, _CPU, _PPO_CLASSIC_LOGSTD1),
                                          held_to="SB3 zoo 1327 at 1M env steps", evidence=_PPO_CLASSIC_LOGSTD1),
                    # the regime as it is: its values are brax's Ant hyperparameters
                    "parallel": TaskPreset(reached=Reached(2892, 2557, 712, 5, 9_961_472, _H100, _PPO_PARALLEL_ANT),
                                           held_to="SB3 zoo 1327 at 1M env steps")},
            # halfcheetah's shape and learning rates: at SAC's usual 3e-4 the ant learned to stand
            # still (benchmarks/NOTES.md)
            "sac": {"classic": TaskPreset(changes=_SAC_QUARTER_FAST,
                                          reached=Reached(2106, 2113, 175, 5, 1_000_000, _CPU, _SAC_CLASSIC_ANT),
                                          held_to="SB3 zoo 4616 at 1M env steps", evidence=_SAC_CLASSIC_ANT),
                    # humanoid's critic layer norm at hopper's one update per 4 env steps: below
                    # the zoo's figure, above humanoid's shape (2990 at one per 8) and the regime
                    # as it is (2220) at the same budget (benchmarks/NOTES.md)
                    "parallel": _sac_parallel(Reached(3949, 3888, 261, 5, 999_936, _H100_NATIVE,
                                                      _SAC_PARALLEL_HALFCHEETAH_ANT),
                                              "SB3 zoo 4616 at 1M env steps",
                                              {**_SAC_HUMANOID_SHAPE, "updates_per_iteration": 32})}},
    # `classic`: humanoid's `parallel` values in 256 envs × 32 steps, a value network of 2 × 256
    # and 10M env steps, which one seed trained in 14 minutes on a CPU. Tianshou's shape, as the
    # other locomotion tasks have it, returned 838 at 1M env steps and 617-646 at 4-5M: the
    # humanoid fell within 120-190 steps (benchmarks/NOTES.md)
    "humanoid": {"ppo": {"classic": TaskPreset(changes={**_HUMANOID_PARALLEL, **_PARALLEL_NETWORKS,
                                                        "num_envs": 256, "rollout_length": 32,
                                                        "num_minibatches": 4, "value_hidden": (256, 256)},
                                               num_timesteps=10_000_000,
                                               reached=Reached(5189, 4781, 2369, 5, 9_994_240, _CPU, _PPO_CLASSIC_HUMANOID),
                                               held_to=_STANDING_STILL, evidence=_PPO_CLASSIC_HUMANOID),
                         # in halfcheetah's 8192 × 8 shape
                         "parallel": _swept("humanoid", {**_HUMANOID_PARALLEL, "num_envs": 8192, "rollout_length": 8},
                                            12_000_000,
                                            Reached(6377, 6332, 848, 5, 11_993_088, _H200, _PPO_PARALLEL_HUMANOID),
                                            _STANDING_STILL)},
                 # layer norm in the critics raised every seed's peak and the IQM of the final
                 # returns (3844 without it; at lr 3e-4, 3359)
                 "sac": {"parallel": _sac_parallel(Reached(5481, 5022, 1879, 5, 1_499_904, _H200_NATIVE,
                                                           _SAC_PARALLEL_HUMANOID),
                                                   "SB3 zoo 6232 at 2M env steps", _SAC_HUMANOID_SHAPE, 1_500_000)}},
    "cartpole": {"ppo": {"quick": TaskPreset(reached=Reached(500, 500, 0, 5, 198_656, _CPU, _PPO_QUICK),
                                             held_to="500, the episode's length")},
                 # every seed balanced by 38.4k env steps (at 20k: IQM 181,
                 # benchmarks/results/cpu/returns_sac_quick_20k.json)
                 "sac": {"quick": TaskPreset(num_timesteps=60_000,
                                             reached=Reached(500, 500, 0, 5, 60_000, _CPU, _SAC_QUICK_CARTPOLES),
                                             held_to="500, the episode's length")}},
    # a learning rate decaying linearly to 0 over 2M env steps: every seed swings up and stays
    # (931-951). At the constant rate the best budget was 1M (IQM 944, one seed of five at 593;
    # tune_ppo_quick_cartpole_swingup_round2): past it seeds that had reached about 940 fell back
    # (662 at 2M); the same decay over 1M returned 689 (benchmarks/NOTES.md)
    "cartpole_swingup": {"ppo": {"quick": TaskPreset(changes={"lr_schedule": "linear"}, num_timesteps=2_000_000,
                                                     reached=Reached(947, 945, 7, 5, 1_998_848, _CPU,
                                                                     _PPO_QUICK_CARTPOLE_SWINGUP),
                                                     held_to=_SWUNG_UP, evidence=_PPO_QUICK_CARTPOLE_SWINGUP)},
                         "sac": {"quick": TaskPreset(num_timesteps=60_000,
                                                     reached=Reached(936, 935, 12, 5, 60_000, _CPU,
                                                                     _SAC_QUICK_CARTPOLES),
                                                     held_to=_SWUNG_UP)}},
    "inverted_pendulum": {
        "ppo": {"quick": TaskPreset(reached=Reached(1000, 1000, 0, 5, 198_656, _CPU, _PPO_QUICK_INVERTED_PENDULUM),
                                    held_to="1000, the episode's length")},
        # every seed at 1000 from 16.6k env steps on (benchmarks/results/cpu/returns_sac_quick_20k.json);
        # 30k for margin
        "sac": {"quick": TaskPreset(num_timesteps=30_000,
                                    reached=Reached(1000, 1000, 0, 5, 30_000, _CPU, _SAC_QUICK_INVERTED_PENDULUM),
                                    held_to="1000, the episode's length")},
    },
    "pendulum": {
        # quick's cartpole settings leave pendulum near a random policy; a dense reward over a
        # short horizon wants γ 0.9, and more epochs per batch
        "ppo": {"quick": TaskPreset(changes={"num_envs": 64, "num_minibatches": 8, "num_epochs": 10,
                                             "gamma": 0.9, "gae_lambda": 0.9}, num_timesteps=600_000,
                                    reached=Reached(-165, -195, 75, 5, 598_016, _CPU, _PPO_QUICK),
                                    evidence="experiments/reports/tune/tune_ppo_quick_pendulum_long")},
        "sac": {"quick": TaskPreset(num_timesteps=12_000,
                                    reached=Reached(-132, -130, 34, 5, 12_000, _CPU,
                                                    "benchmarks/results/cpu/returns_sac_quick.json"))},
    },
}


def _check_algo(algo: str) -> None:
    if algo not in PRESETS:
        raise ValueError(f"unknown algo {algo!r}; allowed: {sorted(PRESETS)}")


def task_preset(algo: str, name: str, env: Optional[str]) -> Optional[TaskPreset]:
    """The entry of ``env``'s table for ``algo``'s regime ``name`` (None: the regime as it is)."""
    return TASKS.get(env or "", {}).get(algo, {}).get(name)


def get(algo: str, name: str, env: Optional[str] = None):
    """``(config, hyperparams)`` of ``algo``'s preset ``name``, as tuned for ``env`` if its table has it."""
    _check_algo(algo)
    table = PRESETS[algo]
    if name not in table:
        raise ValueError(f"unknown preset {name!r} for {algo}; allowed: {sorted(table)}")
    config, hp = table[name]
    tuned = task_preset(algo, name, env)
    if tuned is None or not tuned.changes:
        return config, hp
    fields = {f.name for f in dataclasses.fields(config)}
    return (dataclasses.replace(config, **{k: v for k, v in tuned.changes.items() if k in fields}),
            hp.replace(**{k: v for k, v in tuned.changes.items() if k not in fields}))


def physics_backend(algo: str, name: str, env: Optional[str], backend: Optional[str] = None,
                    tuned: bool = True) -> str:
    """The physics backend a run of preset ``name`` on ``env`` steps: ``backend`` where it names
    one, else the task's entry's (where ``tuned``), else ``"auto"``."""
    if backend not in (None, "auto"):
        return backend
    entry = task_preset(algo, name, env) if tuned else None
    return entry.backend if entry is not None and entry.backend else "auto"


def physics(algo: str, name: str, env: str, backend: Optional[str] = None, tuned: bool = True) -> str:
    """What steps a run of preset ``name`` on ``env`` (``envs.backend_for`` of
    :func:`physics_backend`): ``native`` or ``mjx`` for our own tasks, brax's and Playground's
    envs their own name; raises ValueError for a backend the env refuses."""
    import envs

    return envs.backend_for(env, physics_backend(algo, name, env, backend, tuned))


def machine_kind(platform: str) -> str:
    """``"cpu"`` or ``"accelerator"``, from a JAX platform name (``jax.default_backend()``)."""
    return "cpu" if platform == "cpu" else "accelerator"


def default_name(algo: str, env: str, platform: str) -> str:
    """The preset a run of ``algo`` on ``env`` takes without one, on a JAX ``platform``."""
    _check_algo(algo)
    if machine_kind(platform) != "cpu":
        return "parallel"
    return "classic" if task_preset(algo, "classic", env) is not None else "quick"


def budget(algo: str, name: str, env: Optional[str]) -> int:
    """The env steps a run of preset ``name`` on ``env`` takes when it gives none."""
    _check_algo(algo)
    tuned = task_preset(algo, name, env)
    if tuned is not None and tuned.num_timesteps is not None:
        return tuned.num_timesteps
    return BUDGETS[algo].get(name, BUDGETS[algo]["quick"])


def standing(tuned: TaskPreset) -> str:
    """What a task's entry reached, the figure it is held to and the sweep that chose it."""
    reached = tuned.reached.line() if tuned.reached else "not measured yet"
    held = f"; held to {tuned.held_to}" if tuned.held_to else ""
    chosen = ""
    if tuned.evidence:
        if tuned.evidence.startswith("published: "):
            chosen = f"; values {tuned.evidence}"
        elif tuned.evidence.endswith(".json"):
            chosen = f"; changes trained and measured in {tuned.evidence}"
        else:  # a sweep's report; an entry without changes took its budget from it
            chosen = f"; {'changes' if tuned.changes else 'budget'} chosen by {tuned.evidence}"
    physics = f"; steps {tuned.backend} physics unless --backend names another" if tuned.backend else ""
    return reached + held + chosen + physics


def _measured_instead(algo: str, name: str, env: str) -> str:
    """Where ``env`` has no ``algo`` entry for ``name``: the other algorithm's measured entry of
    the same machine's regime (``quick`` and ``classic`` are a CPU's), as a hint; else ""."""
    regimes = (name,) if name == "parallel" else ("classic", "quick")
    for other in (a for a in PRESETS if a != algo):
        for regime in regimes:
            entry = task_preset(other, regime, env)
            if entry is not None and entry.reached is not None:
                return (f"; {other} {regime} is measured on {env} (IQM {entry.reached.iqm}): "
                        f"rl-jax train --algo {other} --env {env} --preset {regime}")
    return ""


def describe(algo: str, name: str, env: str) -> str:
    """One line on what preset ``name`` is on ``env``: tuned or not, what it reached."""
    tuned = task_preset(algo, name, env)
    if tuned is None:
        return (f"{algo} {name}: the regime as it is; it has no {env} entry, so what it reaches on {env} "
                f"has not been measured (rl-jax list shows what has){_measured_instead(algo, name, env)}")
    changes = ", ".join(f"{k}={v}" for k, v in tuned.changes.items()) or "the regime unchanged"
    return f"{algo} {name} for {env} ({changes}): {standing(tuned)}"
