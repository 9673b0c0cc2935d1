"""Scenario of tests/test_native.py that needs two (forced host) devices, run in a subprocess.

    XLA_FLAGS=--xla_force_host_platform_device_count=2 python -m tests.native_scenarios OUT
"""

import json
import sys

import numpy as np


def main(out: str) -> None:
    import jax

    import envs
    from rl_jax import distributed, ppo
    from rl_jax.utils import as_float_arrays

    assert jax.device_count() == 2, jax.devices()
    env = envs.make("cartpole", backend="native", num_threads=2)
    config = ppo.PPOConfig(num_envs=8, rollout_length=8, num_epochs=2, num_minibatches=2, policy_hidden=(16, 16),
                           value_hidden=(16, 16))
    trainer = ppo.make_trainer(env, config)
    hp = as_float_arrays(ppo.PPOHyperparams(learning_rate=3e-3))
    key = jax.random.key(0)
    s1, _ = jax.jit(lambda s, h: trainer.run(s, h, 3))(jax.jit(trainer.init)(key, hp), hp)

    engine = env.unwrapped.engine
    batches = []
    step_into = engine.step_into

    def counting(out_bits, out_values, bits, packed):
        batches.append(int(np.asarray(bits).shape[0]))
        return step_into(out_bits, out_values, bits, packed)

    engine.step_into = counting
    two = distributed.Sharded(trainer, distributed.make_mesh(), hp, 3)
    s2, _ = two.run(two.init(key, hp), hp)
    diff = max(float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))
               for a, b in zip(jax.tree_util.tree_leaves(s1.learner.params), jax.tree_util.tree_leaves(s2.learner.params)))
    with open(out, "w") as f:
        json.dump({"param_diff": diff, "step_batches": batches,
                   "steps_expected": 3 * config.rollout_length}, f)


if __name__ == "__main__":
    main(sys.argv[1])
