"""The benchmarks' peer: the thesis network in idiomatic eager PyTorch (CPU).

The thesis itself was written in PyTorch; this is what a careful PyTorch version of the
same network looks like, for ``bench/run.py`` to time beside dancejax:

* the audio MLP (``nn.Linear`` + ReLU, 6150 -> 1200 -> 600 -> 172) over all frames at
  once, before the recurrence;
* ``nn.LSTMCell`` x 2 (stack A, 500 units, input = audio embedding ++ previous pose) and
  x 2 (stack B, 500 units), stepped one frame at a time in a Python loop, the previous
  pose fed back each step (its own output; in training the ground truth with probability
  0.3, per step and example: teacher forcing);
* ``nn.Linear`` 500 -> 43 x 4, each joint's quaternion normalised;
* dropout 0.25 on stack A's output in training; Adam, quaternion MSE (sign-invariant, as
  dancejax's), gradient clipping at global norm 1 (as dancejax's optimizer).

Generation runs under ``torch.inference_mode()``. The thread count is set with
``torch.set_num_threads`` to the cores this process may run on, which is what XLA's CPU
client uses too.

Not a dependency of dancejax: ``pip install -e '.[bench]'`` (a CPU build of torch).
Run alone, it prints its figures as JSON lines::

    python bench/torch_peer.py [--only gen_fps_thesis_b1,train_fps_thesis_b32] [--frames 3000]

(names as in ``bench/run.py``, without its ``peer_`` prefix).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch
from torch import nn

AUDIO_DIM = 6150
NUM_JOINTS = 43


def cpu_threads() -> int:
    """Cores this process may run on (its affinity mask; XLA's CPU client sizes its thread
    pool the same way)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class ThesisNet(nn.Module):
    """audio (B, T, 6150) -> poses (B, T, J, 4) unit quaternions, auto-regressive."""

    def __init__(self, audio_dim: int = AUDIO_DIM, encoder_sizes=(1200, 600, 172),
                 num_joints: int = NUM_JOINTS, lstm_a=(500, 500), lstm_b=(500, 500),
                 dropout: float = 0.25):
        super().__init__()
        self.num_joints = num_joints
        pose_dim = num_joints * 4
        layers, prev = [], audio_dim
        for size in encoder_sizes:
            layers += [nn.Linear(prev, size), nn.ReLU()]
            prev = size
        self.encoder = nn.Sequential(*layers)
        sizes_a = (encoder_sizes[-1] + pose_dim, *lstm_a)
        self.stack_a = nn.ModuleList(nn.LSTMCell(i, o) for i, o in zip(sizes_a, sizes_a[1:]))
        sizes_b = (lstm_a[-1], *lstm_b)
        self.stack_b = nn.ModuleList(nn.LSTMCell(i, o) for i, o in zip(sizes_b, sizes_b[1:]))
        self.dropout = nn.Dropout(dropout)
        self.head = nn.Linear(lstm_b[-1], pose_dim)

    def forward(self, audio: torch.Tensor, seed_pose: torch.Tensor,
                target: torch.Tensor | None = None,
                feed_truth: torch.Tensor | None = None) -> torch.Tensor:
        """``audio (B, T, A)``, ``seed_pose (B, J, 4)``; in training ``target (B, T, J, 4)``
        and ``feed_truth (T, B)`` bool (feed ``target[:, t-1]`` into step t)."""
        bsz, steps = audio.shape[:2]
        emb = self.encoder(audio)  # (B, T, E): all frames at once
        cells = list(self.stack_a) + list(self.stack_b)
        states = [(audio.new_zeros(bsz, c.hidden_size), audio.new_zeros(bsz, c.hidden_size))
                  for c in cells]
        prev = seed_pose.reshape(bsz, -1)
        out = []
        for t in range(steps):
            if target is not None and t > 0:
                prev = torch.where(feed_truth[t, :, None], target[:, t - 1].reshape(bsz, -1),
                                   prev)
            x = torch.cat([emb[:, t], prev], dim=-1)
            for i, cell in enumerate(cells):
                if i == len(self.stack_a):
                    x = self.dropout(x)
                states[i] = cell(x, states[i])
                x = states[i][0]
            pose = self.head(x).view(bsz, self.num_joints, 4)
            pose = pose / pose.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            out.append(pose)
            prev = pose.reshape(bsz, -1)
        return torch.stack(out, dim=1)


def quat_mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean of min(|p - t|^2, |p + t|^2) over frames and joints (q and -q are one rotation)."""
    minus = (pred - target).square().sum(-1)
    plus = (pred + target).square().sum(-1)
    return torch.minimum(minus, plus).mean()


def generate(model: ThesisNet, audio: torch.Tensor, seed_pose: torch.Tensor) -> torch.Tensor:
    """Dance for ``audio (B, T, A)``: ``(B, T, J, 4)``, always fed its own output."""
    model.eval()
    with torch.inference_mode():
        return model(audio, seed_pose)


def make_train_step(model: ThesisNet, lr: float = 1e-3, teacher_forcing: float = 0.3,
                    grad_clip: float = 1.0):
    """``step(audio (B, T+1, A), poses (B, T+1, J, 4)) -> loss``: frame 0 seeds the unroll,
    frames 1..T are predicted, as in dancejax's training windows."""
    opt = torch.optim.Adam(model.parameters(), lr=lr)

    def step(audio: torch.Tensor, poses: torch.Tensor) -> float:
        model.train()
        target = poses[:, 1:]
        feed = torch.rand(target.shape[1], target.shape[0]) < teacher_forcing
        pred = model(audio[:, 1:], poses[:, 0], target, feed)
        loss = quat_mse(pred, target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        opt.step()
        return float(loss.detach())

    return step


# ----------------------------------------------------------------------------------------
# Figures


def _unit(x: torch.Tensor) -> torch.Tensor:
    return x / x.norm(dim=-1, keepdim=True)


def gen_fps(batch: int, frames: int, repeats: int = 5, warmup: int = 1) -> dict:
    """Generated frames per second (batch x frames / s), median of ``repeats`` timed runs
    after ``warmup`` untimed ones."""
    torch.manual_seed(0)
    model = ThesisNet()
    audio = torch.randn(batch, frames, AUDIO_DIM)
    seed = _unit(torch.randn(batch, NUM_JOINTS, 4))
    for _ in range(warmup):
        generate(model, audio[:, :min(frames, 100)], seed)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        generate(model, audio, seed)
        times.append(time.perf_counter() - t0)
    return {"value": batch * frames / statistics.median(times), "times_s": times}


def train_fps(batch: int = 32, seq_len: int = 120, steps: int = 5, warmup: int = 1) -> dict:
    """Training frames per second (batch x seq_len x steps / s), median step time of
    ``steps`` timed steps after ``warmup`` untimed ones."""
    torch.manual_seed(0)
    model = ThesisNet()
    step = make_train_step(model)
    audio = torch.randn(batch, seq_len + 1, AUDIO_DIM)
    poses = _unit(torch.randn(batch, seq_len + 1, NUM_JOINTS, 4))
    for _ in range(warmup):
        step(audio, poses)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        step(audio, poses)
        times.append(time.perf_counter() - t0)
    return {"value": batch * seq_len / statistics.median(times), "times_s": times}


FIGURES = ("gen_fps_thesis_b1", "gen_fps_thesis_b16", "train_fps_thesis_b32")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Time the PyTorch peer; JSON lines on stdout.")
    p.add_argument("--only", default=",".join(FIGURES), help=f"subset of {', '.join(FIGURES)}")
    p.add_argument("--threads", type=int, default=cpu_threads(),
                   help="torch threads (default: the cores this process may use)")
    p.add_argument("--frames", type=int, default=3000, help="frames per generation run")
    p.add_argument("--repeats", type=int, default=5, help="timed generation runs (median)")
    p.add_argument("--train-steps", type=int, default=5, help="timed training steps (median)")
    args = p.parse_args(argv)
    wanted = [w.strip() for w in args.only.split(",") if w.strip()]
    unknown = sorted(set(wanted) - set(FIGURES))
    if unknown:
        p.error(f"unknown figure(s): {', '.join(unknown)}")
    torch.set_num_threads(args.threads)
    info = {"threads": args.threads, "torch": torch.__version__}
    for name in wanted:
        batch = int(name.rsplit("_b", 1)[1])
        if name.startswith("gen_"):
            r = gen_fps(batch, args.frames, args.repeats)
        else:
            r = train_fps(batch, 120, args.train_steps)
        print(json.dumps({"name": f"peer_{name}", "value": round(r["value"], 1),
                          "unit": "frames/s",
                          "times_s": [round(t, 4) for t in r["times_s"]], **info}),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
