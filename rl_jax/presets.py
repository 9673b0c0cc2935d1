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
"""

from __future__ import annotations

from typing import Dict, Tuple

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


def get(algo: str, name: str):
    if algo not in PRESETS:
        raise ValueError(f"unknown algo {algo!r}; allowed: {sorted(PRESETS)}")
    table = PRESETS[algo]
    if name not in table:
        raise ValueError(f"unknown preset {name!r} for {algo}; allowed: {sorted(table)}")
    return table[name]
