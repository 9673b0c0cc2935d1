"""Named configurations: ``(static config, traced hyperparameters)`` per algorithm.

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

from rl_jax import ppo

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

PRESETS = {"ppo": PPO_PRESETS}


def get(algo: str, name: str):
    if algo not in PRESETS:
        raise ValueError(f"unknown algo {algo!r}; allowed: {sorted(PRESETS)}")
    table = PRESETS[algo]
    if name not in table:
        raise ValueError(f"unknown preset {name!r} for {algo}; allowed: {sorted(table)}")
    return table[name]
