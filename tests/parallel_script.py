"""Run by tests/training/test_parallel.py in a subprocess with 4 forced CPU devices.

mode "devices": a few train steps on 1 device and on 4 devices with the same global batch;
prints the largest differences as JSON.
mode "process I N PORT": one process of an N-process jax.distributed run on localhost.
"""

import json
import sys

import jax
import numpy as np


def batches(config, steps, seed=0):
    rng = np.random.default_rng(seed)
    b, t, j = config.batch_size, config.seq_len + 1, config.num_joints
    for _ in range(steps):
        q = rng.normal(size=(b, t, j, 4)).astype(np.float32)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        yield {"audio": rng.normal(size=(b, t, config.audio_dim)).astype(np.float32),
               "poses": q, "root": rng.normal(size=(b, t, 3)).astype(np.float32),
               "genre": rng.integers(0, 2, size=(b,)).astype(np.int32)}


def run(devices, steps=3):
    from dancejax.training import step as step_lib
    from dancejax.core.config import get_config

    config = get_config("tiny", num_joints=3, audio_dim=8, batch_size=8, seq_len=6,
                        dropout=0.25, teacher_forcing=0.3, loss="mse+laban")
    mesh = step_lib.make_mesh(devices)
    keys = step_lib.root_keys(0)
    graphdef, state = step_lib.create_state(config, keys["init"])
    state = jax.device_put(state, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
    train_step, _ = step_lib.make_steps(config, graphdef, mesh=mesh)
    weights = step_lib.weights_for(config, 1)
    losses = []
    for step, batch in enumerate(batches(config, steps)):
        batch = step_lib.shard_batch(dict(batch, loss_weights=weights), mesh)
        state, metrics = train_step(state, batch, step_lib.step_key(keys["train"], step))
        losses.append(float(metrics["loss"]))
    return losses, jax.device_get(state["params"])


def main():
    mode = sys.argv[1]
    if mode == "devices":
        l1, p1 = run(1)
        l4, p4 = run(4)
        diffs = jax.tree.leaves(jax.tree.map(lambda a, b: float(np.max(np.abs(a - b))), p1, p4))
        print(json.dumps({"devices": len(jax.devices()), "loss_1": l1, "loss_4": l4,
                          "max_param_diff": max(diffs),
                          "max_loss_diff": max(abs(a - b) for a, b in zip(l1, l4))}))
    elif mode == "process":
        pid, n, port = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
        jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=n, process_id=pid)
        losses, params = run(None)
        from dancejax.training import checkpointer
        print(json.dumps({"process": pid, "devices": len(jax.devices()), "losses": losses,
                          "digest": checkpointer.params_digest(params)}))


if __name__ == "__main__":
    main()
