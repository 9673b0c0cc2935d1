"""rl_jax.logging.RunLogger: the rows it writes, and TensorBoard events that hold them."""

import glob
import json
import math
import os
import struct

import numpy as np


def read_events(folder):
    """``{tag: [(step, value), ...]}`` from the TFRecord event files under ``folder`` (each record:
    8-byte length, 4-byte CRC, an ``Event`` proto, 4-byte CRC)."""
    from tensorboardX.proto.event_pb2 import Event

    out, events = {}, 0
    for path in sorted(glob.glob(os.path.join(folder, "events.*"))):
        data, pos = open(path, "rb").read(), 0
        while pos < len(data):
            (n,) = struct.unpack("<Q", data[pos:pos + 8])
            e = Event()
            e.ParseFromString(data[pos + 12:pos + 12 + n])
            pos += 12 + n + 4
            events += bool(e.summary.value)
            for v in e.summary.value:
                out.setdefault(v.tag, []).append((e.step, v.simple_value))
    return out, events


def test_rows_and_tensorboard_events_hold_the_same_numbers(tmp_path):
    from rl_jax.logging import RunLogger

    n = 6
    metrics = {"env_steps": np.arange(1, n + 1) * 128, "episodes": np.array([0, 2, 0, 1, 3, 0]),
               "episode_return": np.array([9.0, 1.5, 9.0, 2.5, 3.5, 9.0]), "policy_loss": np.linspace(-1, 1, n)}
    log = RunLogger(str(tmp_path), tensorboard=True)
    log.log_chunk(metrics, extra={"wall_seconds": np.arange(n) * 0.5})
    log.log_scalars("eval", {"return_mean": 7.25}, 768)
    log.close()
    rows = [json.loads(line) for line in open(tmp_path / "metrics.jsonl")]
    assert len(rows) == n and rows[1]["episode_return"] == 1.5
    # an iteration that ended no episode has no return (NaN in the rows, no event)
    assert math.isnan(rows[0]["episode_return"]) and math.isnan(rows[5]["episode_return"])
    assert open(tmp_path / "metrics.csv").readline().strip().split(",") == list(rows[0])
    tags, events = read_events(tmp_path / "tb")
    assert events == n + 1  # one event per iteration (and one for the evaluation), all its scalars in it
    steps = [int(s) for s in metrics["env_steps"]]
    assert tags["train/policy_loss"] == [(s, np.float32(v)) for s, v in zip(steps, metrics["policy_loss"])]
    assert tags["train/episode_return"] == [(256, 1.5), (512, 2.5), (640, 3.5)]
    assert tags["train/wall_seconds"][-1] == (768, 2.5)
    assert tags["eval/return_mean"] == [(768, 7.25)]
