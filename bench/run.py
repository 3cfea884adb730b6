"""dancejax's benchmarks, beside its PyTorch peer: one JSON line per figure on stdout.

    python bench/run.py                                  # every figure (about 10 minutes)
    python bench/run.py --only gen_fps_thesis_b1,ratio_gen_thesis_b1
    python bench/run.py --list                           # the names

Each line is ``{"name": ..., "value": ..., "unit": ...}`` plus, where it helps, ``goal``
and ``met`` (the issue's targets), ``note`` (what exactly was run) and the raw times.
``--only`` runs just the jobs that make the named figures (a ratio runs both of its
sides) and prints every figure those jobs make. Progress goes to stderr. BENCHMARKS.md
explains each figure, the machine it was measured on and the limits it runs into.

What is timed:

* ``gen_fps_<preset>_b<B>``: ``generate.generate_poses`` (what ``sample.py`` runs: raw
  float16 features in, 1024-frame compiled chunks, quaternions back in NumPy) for B songs
  of ``--frames`` frames, random parameters of the preset; generated frames (B x frames)
  per second, median of ``--repeats`` runs after a warm-up run. ``compile_gen_*_s`` is
  the warm-up run's time less the median run's.
* ``train_fps_<preset>``: ``step.make_steps``'s jitted step, set up as
  ``loop.train`` does (replicated state, sharded batch), on random windows; frames
  (batch x seq_len) per second, median of ``--train-steps`` steps after two warm-up
  steps. ``compile_train_*_s`` likewise.
* ``peer_*``: ``bench/torch_peer.py`` in a subprocess, with as many torch threads as XLA
  uses here (the cores of this process's affinity mask); ``ratio_*`` = dancejax / peer.
* ``cold_sample_s``: wall time of a fresh ``python sample.py`` on a 3-minute song, the
  second of two runs (``cold_sample_first_s``: the first, with an empty compilation
  cache). ``sample_peak_mb``: the peak resident memory of ``sample.py`` on a 10-minute
  song. Both use ``dancejax/models/default`` when it is there, else a random ``default``-preset
  model exported to a temporary folder (the ``note`` says which).
* ``prep_first_s`` / ``prep_cached_s``: ``python -m dancejax data --prepare`` on the whole
  corpus with an empty feature cache, then again.
* ``profile_*``: where generation time goes (thesis preset): the audio encoder's share,
  the recurrence's time per step and the weight bandwidth and FLOP rate it reaches.
  ``roofline_*``: what the cores reach on a bare matrix-vector chain (bytes) and a large
  matrix product (FLOPs), to hold those against.
* ``bf16_*``: ``--precision bf16`` whatever the hardware (:func:`bf16_graphdef`: the audio
  encoder's first product fed bfloat16 inputs with float32 accumulation), its speed, and
  how far it moves the bundled model's dance (``bf16_angle_diff_deg``).
* ``precision_*``: what ``auto`` rests on (:mod:`dancejax.nn.precision`), bf16 against f32
  timed back to back, in rounds that alternate them (so a busy machine slows both alike):
  batched generation (``generate.generate_poses``) and the live ``Dancer`` (one frame per
  compiled call), and whether ``auto`` picks the faster one on each path here
  (``precision_auto_follows``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PEER = REPO / "bench" / "torch_peer.py"
SONG = REPO / "data" / "salsa" / "music" / "kmacleod_Cuban_Sandwich.ogg"  # 195 s
BUNDLED_MODEL = REPO / "dancejax" / "models" / "default"  # checkpoint.bundled_model()
NUM_JOINTS = 43
AUDIO_DIM = 6150
GENRES = ("indian", "salsa")
CHUNK = 1024  # generate.DEFAULT_CHUNK


def cpu_threads() -> int:
    """Cores this process may use: XLA's CPU client sizes its thread pool by them, and the
    peer gets as many torch threads."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def log(msg: str) -> None:
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def figure(name: str, value, unit: str, **extra) -> dict:
    if isinstance(value, float):
        value = round(value, 4 if abs(value) < 10 else 1)
    return {"name": name, "value": value, "unit": unit, **extra}


@dataclasses.dataclass
class Options:
    frames: int = 3000
    repeats: int = 5
    train_steps: int = 5
    threads: int = 1
    peer_python: str = sys.executable
    tmp: Path = Path(".")
    results: dict = dataclasses.field(default_factory=dict)  # name -> value, for ratios


# ----------------------------------------------------------------------------------------
# dancejax: generation and training


def _skeleton():
    from dancejax.motion import bvh, skeleton

    clip = REPO / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"
    motion = bvh.read(clip)
    return skeleton.Skeleton.from_motion(motion), motion


def bf16_graphdef(graphdef, params):
    """The model at ``--precision bf16`` (:func:`dancejax.nn.precision.graphdef_for`)."""
    from dancejax.nn import precision

    return precision.graphdef_for(graphdef, params, "bf16")


def _random_model(preset: str):
    """A checkpoint.Bundle of the preset with random parameters (speed does not depend on
    their values), the corpus skeleton and neutral statistics."""
    import jax
    import numpy as np

    from dancejax.nn import checkpoint, cell
    from dancejax.nn import stats as stats_lib
    from dancejax.core.config import get_config

    cfg = get_config(preset, num_joints=NUM_JOINTS, num_genres=len(GENRES),
                     audio_dim=AUDIO_DIM)
    _, params = cell.init(cfg, jax.random.key(0))
    skel, _ = _skeleton()
    seed = np.zeros((len(GENRES), NUM_JOINTS, 4), np.float32)
    seed[..., 0] = 1.0
    stats = stats_lib.Stats(audio_mean=np.full(AUDIO_DIM, 0.5, np.float32),
                       audio_std=np.full(AUDIO_DIM, 1.5, np.float32),
                       root_mean=np.zeros(3, np.float32), root_std=np.ones(3, np.float32),
                       seed_poses=seed)
    return checkpoint.Bundle(config=cfg, skeleton=skel, stats=stats, genres=GENRES, info={},
                             params=params, path=Path(f"<random {preset}>"))


def _raw_features(frames: int):
    """Raw STFT-magnitude-like features (frames, 6150) float16, as clips.song_features."""
    import numpy as np

    rng = np.random.default_rng(0)
    return rng.gamma(1.0, 3.0, size=(frames, AUDIO_DIM)).astype(np.float16)


def _time_runs(fn: Callable[[], object], repeats: int) -> tuple[float, list[float]]:
    """(first call's seconds, the next ``repeats`` calls' seconds)."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return first, times


def job_gen(preset: str, batch: int, bf16: bool = False, f32: bool = False
            ) -> Callable[[Options], Iterator[dict]]:
    """``gen_fps_<preset>_b<B>`` in the precision sample.py uses by default here (``auto``,
    :mod:`dancejax.nn.precision`); ``f32``: the same in f32 (``..._f32``); ``bf16``: bf16
    products whatever the hardware (``bf16_...``)."""
    prefix = "bf16_" if bf16 else ""
    suffix = "_f32" if f32 else ""

    def run(opt: Options) -> Iterator[dict]:
        from dancejax.nn import precision
        from dancejax.dancing import generate

        loaded = _random_model(preset)
        chosen, why = precision.resolve("bf16" if bf16 else "f32" if f32 else "auto")
        graphdef = precision.graphdef_for(loaded.graphdef, loaded.params, chosen)
        feats = _raw_features(opt.frames)
        songs = [feats] * batch  # the same song B times: the work does not depend on it
        first, times = _time_runs(
            lambda: generate.generate_poses(loaded, songs, chunk_size=CHUNK,
                                              graphdef=graphdef), opt.repeats)
        med = statistics.median(times)
        fps = batch * opt.frames / med
        note = (f"generate.generate_poses, {batch} x {opt.frames} frames, chunks of "
                f"{CHUNK}, random {preset} parameters, median of {opt.repeats}; precision "
                f"{chosen} ({why})")
        yield figure(f"{prefix}gen_fps_{preset}_b{batch}{suffix}", fps, "frames/s", note=note,
                     times_s=[round(t, 4) for t in times], threads=opt.threads,
                     precision=chosen)
        if not (bf16 or f32):
            yield figure(f"compile_gen_{preset}_b{batch}_s", max(first - med, 0.0), "s",
                         note="first call less a steady one (trace, lower, XLA compile)")
    return run


def _random_batch(cfg, batch: int, seq_len: int):
    import numpy as np

    rng = np.random.default_rng(0)
    q = rng.normal(size=(batch, seq_len + 1, NUM_JOINTS, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return {"audio": rng.normal(size=(batch, seq_len + 1, cfg.audio_dim)).astype(np.float32),
            "poses": q, "root": np.zeros((batch, seq_len + 1, 3), np.float32),
            "genre": np.zeros(batch, np.int32)}


def _batched_step(cfg, graphdef):
    """The diagnostic of ``job_train(batched=True)``: the model and loss called once on the
    whole batch with one key (not how dancejax trains)."""
    import jax
    import optax

    from dancejax.nn import cell, losses, unroll
    from dancejax.training import step as step_lib

    tx = step_lib.make_optimizer(cfg)

    def loss_fn(params, b, key):
        audio, seed, target, root, genre = step_lib.split_window(b)
        pred, _ = unroll.unroll_poses(cell.merge(graphdef, params), audio, seed, target,
                                      key=key, genre=genre)
        return losses.total_loss(pred, target, b["loss_weights"], cfg.fps)

    @jax.jit
    def step(state, b, key):
        grads, terms = jax.grad(loss_fn, has_aux=True)(state["params"], b, key)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        return {"params": optax.apply_updates(state["params"], updates),
                "opt_state": opt_state, "step": state["step"] + 1}, terms

    return step


def job_train(preset: str, name: str, batched: bool = False, bf16: bool = False,
              backward: str = "autodiff", overrides: dict | None = None
              ) -> Callable[[Options], Iterator[dict]]:
    """``batched``: a diagnostic; the same model and loss called once on the whole batch
    with one key, instead of make_steps's vmap over per-example losses (whose keys come
    from each example's index). It shows what that vmap costs; it is not how dancejax
    trains. ``bf16``: the what-if of :func:`bf16_graphdef`. ``backward``: the config's
    ``backward`` ("custom": :mod:`dancejax.nn.recurrence`'s VJP). ``overrides``: config keys
    on top of the preset (``audio_features="compact"``: the audio size follows)."""
    def run(opt: Options) -> Iterator[dict]:
        import jax
        from jax.sharding import NamedSharding, PartitionSpec as P

        from dancejax.core.config import get_config
        from dancejax.training import step as step_lib

        cfg = get_config(preset, num_joints=NUM_JOINTS, num_genres=len(GENRES),
                         audio_dim=AUDIO_DIM)
        if "_b32" in name:
            cfg = cfg.replace(batch_size=32, seq_len=120)
        cfg = cfg.replace(backward=backward, **(overrides or {}))
        from dancejax.audio import music_features

        cfg = cfg.replace(audio_dim=music_features.feature_dim(cfg.audio_features))
        keys = step_lib.root_keys(cfg.seed)
        mesh = step_lib.make_mesh(1)
        graphdef, state = step_lib.create_state(cfg, keys["init"])
        if bf16:
            graphdef = bf16_graphdef(graphdef, state["params"])
        state = jax.device_put(state, NamedSharding(mesh, P()))
        weights = step_lib.weights_for(cfg, 4)  # every loss term on (arrays: same program)
        batch = step_lib.shard_batch(dict(_random_batch(cfg, cfg.batch_size, cfg.seq_len),
                                           loss_weights=weights), mesh)
        if not batched:
            step, _ = step_lib.make_steps(cfg, graphdef, None, mesh)
        else:
            step = _batched_step(cfg, graphdef)
        box = {"state": state, "i": 0}

        def one_step():
            box["state"], metrics = step(box["state"], batch,
                                         step_lib.step_key(keys["train"], box["i"]))
            box["i"] += 1
            jax.block_until_ready(metrics)

        # the second call is a warm-up too: a recompile there shows, not pollutes the median
        first, (second, *times) = _time_runs(one_step, opt.train_steps + 1)
        med = statistics.median(times)
        frames = cfg.batch_size * cfg.seq_len
        what = ("ONE batched call, one key (diagnostic, not the training semantics)"
                if batched else "step.make_steps")
        if bf16:
            what = ("WHAT-IF --precision bf16 (the encoder's first product: bf16 inputs, f32 "
                    "accumulation and parameters); " + what)
        what += "".join(f", {k}={v}" for k, v in (overrides or {}).items())
        note = (f"{what}, {preset} preset, batch {cfg.batch_size} x {cfg.seq_len} frames, "
                f"loss {cfg.loss}, backward {cfg.backward}, median of {opt.train_steps} "
                f"steps")
        yield figure(name, frames / med, "frames/s", note=note,
                     step_s=[round(t, 4) for t in times], second_step_s=round(second, 4),
                     threads=opt.threads)
        if not (batched or bf16 or backward != "autodiff"):
            yield figure(f"compile_{name.replace('_fps', '')}_s", max(first - med, 0.0), "s",
                         note="first step less a steady one")
    return run


def job_bf16_quality(opt: Options) -> Iterator[dict]:
    """How far the bf16 what-if moves a trained model's dance: the bundled model on a
    3-minute song, the angle between each joint's f32 and bf16 rotation, per frame."""
    import numpy as np

    from dancejax.nn import checkpoint
    from dancejax.corpus import clips
    from dancejax.dancing import generate

    if not BUNDLED_MODEL.is_dir():
        yield figure("bf16_angle_diff_deg", None, "deg", note="needs dancejax/models/default")
        return
    loaded = checkpoint.Bundle.load(BUNDLED_MODEL)
    feats = clips.song_features(SONG, loaded.fps, None)[:180 * 30]  # 3 minutes, as the test
    ref = generate.generate_poses(loaded, [feats])[0]
    got = generate.generate_poses(loaded, [feats],
                                    graphdef=bf16_graphdef(loaded.graphdef, loaded.params))[0]
    dot = np.abs(np.sum(ref.astype(np.float64) * got, axis=-1)).clip(0.0, 1.0)
    angle = np.degrees(2.0 * np.arccos(dot))  # (T, J)
    minute = int(60 * loaded.fps)
    per_minute = [round(float(angle[i:i + minute].mean()), 4)
                  for i in range(0, len(angle), minute)]
    yield figure("bf16_angle_diff_deg", float(angle.mean()), "deg",
                 note=f"dancejax/models/default on {SONG.name} ({len(angle)} frames): mean over "
                      f"frames and joints of the angle between the f32 and the bf16 "
                      f"rotations (--precision bf16; guard: mean < 0.1, max < 1.5)", p99=round(float(np.percentile(angle, 99)), 4),
                 max=round(float(angle.max()), 4), per_minute_mean=per_minute)


# ----------------------------------------------------------------------------------------
# Where generation time goes


def _param_bytes_and_macs(loaded) -> dict:
    """Per generated frame at batch 1: bytes of the weights the recurrence reads (every LSTM
    kernel and the head) and multiply-adds of the encoder and of the recurrence."""
    import numpy as np
    import jax

    flat = jax.tree_util.tree_flatten_with_path(loaded.params)[0]
    out = {"recurrent_bytes": 0, "recurrent_macs": 0, "encoder_macs": 0}
    for path, leaf in flat:
        name = "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)
        size = int(np.prod(leaf.shape))
        is_kernel = name.endswith("kernel")
        if name.startswith("encoder"):
            out["encoder_macs"] += size if is_kernel else 0
        else:
            out["recurrent_bytes"] += size * leaf.dtype.itemsize
            out["recurrent_macs"] += size if is_kernel else 0
    return out


def job_profile(preset: str, batch: int) -> Callable[[Options], Iterator[dict]]:
    def run(opt: Options) -> Iterator[dict]:
        import jax
        import jax.numpy as jnp
        import numpy as np

        from dancejax.nn import cell
        from dancejax.dancing import generate

        loaded = _random_model(preset)
        raw = np.stack([_raw_features(CHUNK)] * batch)
        mean = jnp.asarray(loaded.stats.audio_mean)
        std = jnp.asarray(loaded.stats.audio_std)
        carry = loaded.model().init_carry(batch)
        pose = jnp.asarray(loaded.stats.seed_poses[np.zeros(batch, int)])

        def whole():
            out = generate.unroll_chunk_jit(loaded.graphdef, loaded.params, raw, (mean, std),
                                              pose, carry, None)
            jax.block_until_ready(out)

        @jax.jit
        def encode_only(params, raw):
            audio = (jnp.log1p(raw.astype(jnp.float32)) - mean) / std
            return cell.merge(loaded.graphdef, params).encode(audio)

        def encoder():
            encode_only(loaded.params, raw).block_until_ready()

        _, t_whole = _time_runs(whole, opt.repeats)
        _, t_enc = _time_runs(encoder, opt.repeats)
        whole_s, enc_s = min(t_whole), min(t_enc)  # min: the least disturbed run of each
        scan_s = max(whole_s - enc_s, 1e-9)
        cost = _param_bytes_and_macs(loaded)
        tag = f"{preset}_b{batch}"
        note = f"one {CHUNK}-frame chunk x {batch}, min of {opt.repeats}"
        yield figure(f"profile_gen_{tag}_encoder_share", 100.0 * enc_s / whole_s, "%",
                     note=note + "; normalisation + audio MLP over all frames",
                     encoder_s=round(enc_s, 4), chunk_s=round(whole_s, 4))
        yield figure(f"profile_gen_{tag}_step_us", 1e6 * scan_s / CHUNK, "us/step",
                     note="the recurrence (chunk less encoder) per time step")
        yield figure(f"profile_gen_{tag}_weight_gbps", cost["recurrent_bytes"] * CHUNK
                     / scan_s / 1e9, "GB/s",
                     note=f"{cost['recurrent_bytes'] / 1e6:.1f} MB of LSTM + head weights "
                          f"read per step")
        yield figure(f"profile_gen_{tag}_gflops", 2 * batch * CHUNK * (
            cost["recurrent_macs"] + cost["encoder_macs"]) / whole_s / 1e9, "GFLOP/s",
                     note=f"{2 * cost['recurrent_macs'] / 1e6:.1f} MFLOP recurrence + "
                          f"{2 * cost['encoder_macs'] / 1e6:.1f} MFLOP encoder per frame")
    return run


def job_roofline(opt: Options) -> Iterator[dict]:
    """What this machine's cores reach on the two kinds of work generation is made of: a
    matrix-vector product whose weights must stream in every step (batch 1: bytes), and a
    large matrix product (the audio encoder, big batches: FLOPs), f32 and bf16 inputs."""
    import jax
    import jax.numpy as jnp

    def matvec_gbps(megabytes: float) -> float:
        n = 2000
        k = int(megabytes * 1e6 / 4 / n)
        w = jax.random.normal(jax.random.key(0), (k, n))
        reps = max(10, int(3e9 / (4 * k * n)))

        @jax.jit
        def chain(w, x):  # each product needs the previous one, as in the recurrence
            def body(h, _):
                return h + 1e-6 * (h @ w)[:, :1], None
            return jax.lax.scan(body, x, None, length=reps)[0]

        x = jnp.ones((1, k))
        _, times = _time_runs(lambda: chain(w, x).block_until_ready(), 3)
        return 4 * k * n * reps / min(times) / 1e9

    def gemm_gflops(dtype) -> float:
        m, k, n = 3840, AUDIO_DIM, 1200  # the encoder's first layer on a 32 x 120 batch
        x = jax.random.normal(jax.random.key(1), (m, k))
        w = jax.random.normal(jax.random.key(2), (k, n))
        f = jax.jit(lambda x, w: jnp.dot(x.astype(dtype), w.astype(dtype),
                                         preferred_element_type=jnp.float32))
        _, times = _time_runs(lambda: f(x, w).block_until_ready(), 5)
        return 2 * m * k * n / min(times) / 1e9

    for mb in (31.1, 256.0):
        yield figure(f"roofline_matvec_{int(mb)}mb_gbps", matvec_gbps(mb), "GB/s",
                     note=f"a chain of (1 x K) @ (K x 2000) f32 products, {mb:g} MB of "
                          f"weights (31 MB: one thesis generation step), best of 3")
    for name, dtype in (("f32", jnp.float32), ("bf16", jnp.bfloat16)):
        yield figure(f"roofline_gemm_{name}_gflops", gemm_gflops(dtype), "GFLOP/s",
                     note=f"(3840 x 6150) @ (6150 x 1200), {name} inputs, f32 accumulation, "
                          f"best of 5")


# ----------------------------------------------------------------------------------------
# The peer


def job_peer(name: str) -> Callable[[Options], Iterator[dict]]:
    def run(opt: Options) -> Iterator[dict]:
        cmd = [opt.peer_python, str(PEER), "--only", name[len("peer_"):], "--threads",
               str(opt.threads), "--frames", str(opt.frames), "--repeats", str(opt.repeats),
               "--train-steps", str(opt.train_steps)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
        if r.returncode != 0 or not lines:
            why = (r.stderr.strip().splitlines() or ["no output"])[-1]
            if "No module named 'torch'" in r.stderr:
                why = "torch is not installed: pip install -e '.[bench]' (a CPU build)"
            yield figure(name, None, "frames/s", note=f"peer failed: {why}")
            return
        yield from lines
    return run


def job_ratio(name: str, ours: str, peer: str, goal: float
              ) -> Callable[[Options], Iterator[dict]]:
    def run(opt: Options) -> Iterator[dict]:
        a, b = opt.results.get(ours), opt.results.get(peer)
        value = a / b if a and b else None
        yield figure(name, value, "x", goal=f">= {goal:g}",
                     met=None if value is None else value >= goal,
                     note=f"{ours} / {peer}")
    return run


def job_roofline_share(opt: Options) -> Iterator[dict]:
    """The thesis training step's achieved GFLOP/s (6 FLOPs per weight per frame: forward
    2, backward 4) over the cores' own f32 GEMM rate."""
    from dancejax.nn import cell
    from dancejax.core.config import get_config
    from flax import nnx

    fps, peak = opt.results.get("train_fps_thesis_b32"), opt.results.get(
        "roofline_gemm_f32_gflops")
    cfg = get_config("thesis", num_joints=NUM_JOINTS, num_genres=len(GENRES),
                     audio_dim=AUDIO_DIM)
    weights = cell.count_params(nnx.eval_shape(
        lambda: cell.DanceModel(cfg, rngs=nnx.Rngs(0))))
    achieved = 6 * weights * fps / 1e9 if fps else None
    value = achieved / peak if achieved and peak else None
    yield figure("train_thesis_roofline_share", value, "x", goal=">= 0.8",
                 met=None if value is None else value >= 0.8,
                 note=(f"6 x {weights / 1e6:.1f} M weights x train_fps_thesis_b32 = "
                       f"{achieved or 0:.1f} GFLOP/s over roofline_gemm_f32_gflops"))


# ----------------------------------------------------------------------------------------
# Whole programs: cold sample.py, its peak memory, data preparation


def _song(seconds: float, tmp: Path) -> Path:
    """``SONG`` cut or looped to exactly ``seconds`` as a wav at its own rate and channels
    (a 10-minute song is then as heavy to decode as a real one)."""
    import soundfile as sf

    out = tmp / f"song_{int(seconds)}s.wav"
    if out.exists():
        return out
    y, sr = sf.read(str(SONG), dtype="float32", always_2d=True)
    n = int(round(seconds * sr))
    reps = math.ceil(n / len(y))
    with sf.SoundFile(str(out), "w", samplerate=sr, channels=y.shape[1],
                      subtype="PCM_16") as f:
        for _ in range(reps):  # in blocks: one huge write is what crashed before
            take = min(len(y), n)
            f.write(y[:take])
            n -= take
    return out


def _model_for_sample(tmp: Path) -> tuple[Path, str]:
    """dancejax/models/default if bundled, else a random default-preset model exported once."""
    if BUNDLED_MODEL.is_dir():
        return BUNDLED_MODEL, "dancejax/models/default (bundled)"
    path = tmp / "random-default"
    if not path.exists():
        import jax
        import numpy as np

        from dancejax.motion import skeleton
        from dancejax.nn import checkpoint, cell
        from dancejax.nn import stats as stats_lib
        from dancejax.core.config import get_config

        skel, motion = _skeleton()
        root, quats = skeleton.motion_to_pose(motion)
        cfg = get_config("default", num_joints=skel.num_joints, num_genres=len(GENRES),
                         audio_dim=AUDIO_DIM)
        _, params = cell.init(cfg, jax.random.key(0))
        stats = {"audio_mean": [0.5] * AUDIO_DIM, "audio_std": [1.5] * AUDIO_DIM,
                 "root_mean": root.mean(axis=0), "root_std": [1.0, 1.0, 1.0],
                 "seed_poses": [quats[1]] * len(GENRES)}
        stats = stats_lib.Stats(**{k: np.asarray(v, np.float32) for k, v in stats.items()})
        checkpoint.Bundle(config=cfg, skeleton=skel, stats=stats, genres=tuple(GENRES),
                          info={"note": "random parameters, for bench/run.py"},
                          params=params).save(path)
    return path, "random default-preset model (dancejax/models/default is not there yet)"


# A small Python between the benchmark and sample.py: a child's ru_maxrss counts the memory
# of the process it was forked from until its exec, so sample.py must not be forked from
# this process (gigabytes by the time the training figures are done).
_MEASURE = r"""
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
code = subprocess.call(sys.argv[2:])
wall = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0  # KiB on Linux
with open(sys.argv[1], "w") as f:
    json.dump({"code": code, "wall_s": wall, "peak_mb": peak}, f)
"""


def _run_sample(model: Path, song: Path, out: Path, env: dict) -> tuple[float, float]:
    """(wall seconds, peak resident memory in MB) of one fresh ``python sample.py``."""
    cmd = [sys.executable, str(REPO / "sample.py"), "--checkpoint", str(model), "--audio",
           str(song), "--out", str(out), "--overwrite"]
    result = out.with_suffix(".measure.json")
    r = subprocess.run([sys.executable, "-c", _MEASURE, str(result), *cmd], env=env,
                       cwd=str(REPO), capture_output=True, text=True)
    measured = json.loads(result.read_text()) if result.exists() else {"code": r.returncode}
    if r.returncode != 0 or measured["code"] != 0:
        raise RuntimeError(f"sample.py exited {measured['code']}: {r.stderr[-500:]}")
    return measured["wall_s"], measured["peak_mb"]


def job_cold_sample(opt: Options) -> Iterator[dict]:
    model, which = _model_for_sample(opt.tmp)
    song = _song(180.0, opt.tmp)
    env = dict(os.environ, DANCEJAX_CACHE=str(opt.tmp / "sample-cache"))  # empty at first
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    first, _ = _run_sample(model, song, opt.tmp / "cold1.bvh", env)
    second, peak = _run_sample(model, song, opt.tmp / "cold2.bvh", env)
    note = f"python sample.py on a 180 s song (wav), {which}"
    yield figure("cold_sample_first_s", first, "s", note=note + "; empty compilation cache")
    yield figure("cold_sample_s", second, "s", goal="<= 15", met=second <= 15,
                 note=note + "; compilation cache filled by the first run", peak_mb=round(peak))


def job_sample_peak(opt: Options, seconds: float = 600.0, name: str = "sample_peak_mb"
                    ) -> Iterator[dict]:
    model, which = _model_for_sample(opt.tmp)
    song = _song(seconds, opt.tmp)
    env = dict(os.environ, DANCEJAX_CACHE=str(opt.tmp / "sample-cache"))
    wall, peak = _run_sample(model, song, opt.tmp / "peak.bvh", env)
    yield figure(name, peak, "MB", goal="<= 1024", met=peak <= 1024,
                 note=f"peak RSS (ru_maxrss) of python sample.py on a {seconds:g} s song (wav, "
                      f"the source's rate and channels), {which}", wall_s=round(wall, 2))


def job_sample_peak_hour(opt: Options) -> Iterator[dict]:
    yield from job_sample_peak(opt, 3600.0, "sample_peak_hour_mb")


def job_prep(opt: Options) -> Iterator[dict]:
    cache = opt.tmp / "prep-cache"
    cmd = [sys.executable, "-m", "dancejax", "data", "--data", str(REPO / "data"), "--prepare",
           "--cache", str(cache)]
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=str(REPO))
        times.append(time.perf_counter() - t0)
        if r.returncode != 0:
            raise RuntimeError(f"dancejax.corpus.dataset --prepare exited {r.returncode}: "
                               f"{r.stderr[-500:]}")
    note = "python -m dancejax data --data data --prepare --cache <empty folder>"
    yield figure("prep_first_s", times[0], "s", goal="<= 60", met=times[0] <= 60, note=note)
    yield figure("prep_cached_s", times[1], "s", goal="<= 3", met=times[1] <= 3,
                 note=note + ", run again")


# ----------------------------------------------------------------------------------------
# The table of jobs


@dataclasses.dataclass(frozen=True)
class Job:
    makes: tuple[str, ...]
    run: Callable[[Options], Iterator[dict]]
    needs: tuple[str, ...] = ()  # figures (of other jobs) it reads


# ----------------------------------------------------------------------------------------
# The live Dancer (batch 1, the bundled model, the song at its own 44.1 kHz stereo)


def _live_feed(d, y: np.ndarray, sr: int, block: int, paced: bool = False) -> dict:
    """Feed ``y`` in blocks (at the song's speed when ``paced``): the real-time factor and
    the per-frame latency (the audio each frame waited for plus its feed's compute)."""
    lat, start, c0 = [], time.monotonic(), d.compute_s
    for i in range(0, len(y), block):
        before = d.compute_s
        frames = d.feed(y[i:i + block], sr)
        lat.extend(frames.lookahead + (d.compute_s - before))
        if paced:
            time.sleep(max(0.0, start + (i + block) / sr - time.monotonic()))
    d.flush()
    lat = np.asarray(lat[:-30])  # the song's last second waits for its end, not for audio
    return {"rtf": (len(y) / sr) / (d.compute_s - c0), "mean_ms": float(1000 * lat.mean()),
            "max_ms": float(1000 * lat.max()), "p99_ms": float(1000 * np.percentile(lat, 99))}


def job_live(opt: Options) -> Iterator[dict]:
    import soundfile as sf

    from dancejax.audio import decode
    from dancejax.dancing import dancer

    d = dancer.Dancer.load(BUNDLED_MODEL, genre="salsa").warm_up()
    y, sr = sf.read(SONG, dtype="float32", always_2d=True)
    y = y[:sr * 60]
    y16 = decode.load(SONG)[:decode.SAMPLE_RATE * 60]
    note = f"Dancer.feed, bundled model, {d.precision}, 60 s of a song"
    for block in (441, 4096):
        r = _live_feed(d, y, sr, block)
        yield figure(f"live_rtf_b{block}", r["rtf"], "x", goal=">= 10", met=r["rtf"] >= 10,
                     note=f"{note} at {sr} Hz stereo, blocks of {block} samples, fed as "
                          f"fast as it goes")
        if block == 441:
            yield figure("live_latency_44k_ms", r["mean_ms"], "ms", max_ms=round(r["max_ms"], 1),
                         p99_ms=round(r["p99_ms"], 1),
                         note=f"{note} at {sr} Hz in 10-ms blocks: per frame the audio it "
                              f"waited for (its chunk, the STFT look-ahead, soxr's bursts, "
                              f"the block) plus its feed's compute")
    r = _live_feed(d, y16, decode.SAMPLE_RATE, 160)
    yield figure("live_latency_ms", r["mean_ms"], "ms", goal="<= 150", met=r["max_ms"] <= 150,
                 max_ms=round(r["max_ms"], 1), p99_ms=round(r["p99_ms"], 1),
                 rtf=round(r["rtf"], 2),
                 note=f"{note} at 16 kHz (the rate the model hears: no resampler) in 10-ms "
                      f"blocks: per frame the audio it waited for plus its feed's compute")
    r = _live_feed(d, y[:sr * 20], sr, 441, paced=True)
    yield figure("live_paced_rtf", r["rtf"], "x", max_ms=round(r["max_ms"], 1),
                 note=f"{note} at {sr} Hz, 20 s fed at the song's own speed in 10-ms blocks "
                      f"(the cores idle between frames: colder caches than back to back)")


def _alternate(runs: dict[str, Callable[[], float]], rounds: int) -> dict[str, list[float]]:
    """Each of ``runs`` once to warm up, then ``rounds`` rounds of each in turn: per name its
    figures (whatever each call returns)."""
    for fn in runs.values():
        fn()
    out: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(rounds):
        for k, fn in runs.items():
            out[k].append(fn())
    return out


def job_precision(opt: Options) -> Iterator[dict]:
    """bf16 against f32 per path, back to back (see the module docstring)."""
    import soundfile as sf

    from dancejax.nn import checkpoint, precision
    from dancejax.dancing import dancer, generate

    rounds = max(opt.repeats, 3)
    gen = {}
    for preset, batch in (("thesis", 16), ("default", 1)):
        loaded = _random_model(preset)
        feats = _raw_features(min(opt.frames, 2 * CHUNK))
        graphdefs = {p: precision.graphdef_for(loaded.graphdef, loaded.params, p)
                     for p in ("f32", "bf16")}

        def one(g, loaded=loaded, feats=feats, batch=batch):
            t0 = time.perf_counter()
            generate.generate_poses(loaded, [feats] * batch, chunk_size=CHUNK, graphdef=g)
            return batch * len(feats) / (time.perf_counter() - t0)

        fps = _alternate({p: (lambda g=g: one(g)) for p, g in graphdefs.items()}, rounds)
        med = {p: statistics.median(v) for p, v in fps.items()}
        ratio = med["bf16"] / med["f32"]
        gen[(preset, batch)] = ratio
        yield figure(f"precision_gen_{preset}_b{batch}_bf16_over_f32", ratio, "x",
                     f32_fps=round(med["f32"], 1), bf16_fps=round(med["bf16"], 1),
                     runs={p: [round(x, 1) for x in v] for p, v in fps.items()},
                     note=f"generate.generate_poses, {batch} x {len(feats)} frames, random "
                          f"{preset} parameters; frames/s, median of {rounds} rounds that "
                          f"alternate bf16 and f32")
    bundle = (checkpoint.Bundle.load(BUNDLED_MODEL) if BUNDLED_MODEL.is_dir()
              else _random_model("default"))
    y, sr = sf.read(SONG, dtype="float32", always_2d=True)
    y = y[sr * 20:sr * 30]
    live = {p: dancer.Dancer(bundle, genre="salsa", precision=p).warm_up()
            for p in ("f32", "bf16")}

    def feed(d):
        c0, n = d.compute_s, 0
        for i in range(0, len(y), 441):
            n += len(d.feed(y[i:i + 441], sr).index)
        n += len(d.flush().index)
        return 1000.0 * (d.compute_s - c0) / n

    ms = _alternate({p: (lambda d=d: feed(d)) for p, d in live.items()}, rounds)
    med = {p: statistics.median(v) for p, v in ms.items()}
    live_ratio = med["f32"] / med["bf16"]  # > 1: bf16 faster
    yield figure("precision_live_bf16_over_f32", live_ratio, "x",
                 f32_ms_per_frame=round(med["f32"], 3), bf16_ms_per_frame=round(med["bf16"], 3),
                 runs_ms={p: [round(x, 3) for x in v] for p, v in ms.items()},
                 note=f"Dancer.feed, {bundle.path.name}, 10 s at {sr} Hz stereo in 10-ms "
                      f"blocks, one frame per compiled call; speed ratio (f32 ms a frame / "
                      f"bf16 ms a frame), median of {rounds} alternating rounds")
    batch_pick, batch_why = precision.resolve("auto", path="batch", environ={})
    live_pick, live_why = precision.resolve("auto", path="live", environ={})
    faster_batch = "bf16" if all(r > 1.0 for r in gen.values()) else "f32"
    faster_live = "bf16" if live_ratio > 1.0 else "f32"
    yield figure("precision_auto_follows", batch_pick == faster_batch and live_pick == faster_live,
                 "", batch=f"{batch_pick} ({batch_why}); faster here: {faster_batch}",
                 live=f"{live_pick} ({live_why}); faster here: {faster_live}",
                 note="whether auto picks the faster precision on each path on this machine "
                      "(DANCEJAX_PRECISION unset)")


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def job_live_memory(opt: Options, minutes: int = 30) -> Iterator[dict]:
    import soundfile as sf

    from dancejax.audio import stft
    from dancejax.dancing import dancer

    d = dancer.Dancer.load(BUNDLED_MODEL, genre="salsa").warm_up()
    y, sr = sf.read(SONG, dtype="float32", always_2d=True)
    frames, mem, fed = 0, [], 0
    while fed < minutes * 60 * sr:
        for i in range(0, sr * 60, 4096):  # a minute of the song (looped), 4096 at a time
            piece = y[(fed + i) % len(y):][:min(4096, sr * 60 - i)]
            if len(piece) < min(4096, sr * 60 - i):
                piece = np.concatenate([piece, y[:min(4096, sr * 60 - i) - len(piece)]])
            frames += len(d.feed(piece, sr).index)
        fed += sr * 60
        mem.append(_rss_mb())
    frames += len(d.flush().index)
    want = stft.num_frames(fed, sr, d.fps)
    growth = float(max(mem[1:]) - mem[0])
    yield figure("live_memory_30min_growth_mb", growth, "MB", goal="<= 20",
                 met=growth <= 20 and frames == want, drop_mb=round(mem[0] - min(mem), 1),
                 frames=int(frames), frames_expected=int(want), dropped=int(want - frames),
                 rss_mb=[round(m) for m in mem],
                 note=f"Dancer.feed, bundled model, {minutes} min of {sr} Hz stereo in "
                      f"4096-sample blocks: the RSS's largest rise over its value after "
                      f"minute 1 (drop_mb: its largest fall, memory the allocator gave back)")


def _gen(preset: str, b: int) -> Job:
    return Job((f"gen_fps_{preset}_b{b}", f"compile_gen_{preset}_b{b}_s"), job_gen(preset, b))


def _profile(preset: str, b: int) -> Job:
    tag = f"{preset}_b{b}"
    return Job(tuple(f"profile_gen_{tag}_{x}"
                     for x in ("encoder_share", "step_us", "weight_gbps", "gflops")),
               job_profile(preset, b))


# In this order, so that each ratio's two sides are measured one right after the other.
JOBS: tuple[Job, ...] = (
    _gen("thesis", 1),
    Job(("peer_gen_fps_thesis_b1",), job_peer("peer_gen_fps_thesis_b1")),
    Job(("ratio_gen_thesis_b1",), job_ratio("ratio_gen_thesis_b1", "gen_fps_thesis_b1",
                                            "peer_gen_fps_thesis_b1", 1.5),
        needs=("gen_fps_thesis_b1", "peer_gen_fps_thesis_b1")),
    _gen("thesis", 16),
    Job(("peer_gen_fps_thesis_b16",), job_peer("peer_gen_fps_thesis_b16")),
    Job(("ratio_gen_thesis_b16",), job_ratio("ratio_gen_thesis_b16", "gen_fps_thesis_b16",
                                             "peer_gen_fps_thesis_b16", 1.5),
        needs=("gen_fps_thesis_b16", "peer_gen_fps_thesis_b16")),
    Job(("gen_fps_thesis_b16_f32",), job_gen("thesis", 16, f32=True)),
    Job(("train_fps_thesis_b32", "compile_train_thesis_b32_s"),
        job_train("thesis", "train_fps_thesis_b32")),
    Job(("peer_train_fps_thesis_b32",), job_peer("peer_train_fps_thesis_b32")),
    Job(("ratio_train_thesis_b32",), job_ratio("ratio_train_thesis_b32", "train_fps_thesis_b32",
                                               "peer_train_fps_thesis_b32", 1.4),
        needs=("train_fps_thesis_b32", "peer_train_fps_thesis_b32")),
    Job(("train_fps_thesis_b32_custom_vjp",),
        job_train("thesis", "train_fps_thesis_b32_custom_vjp", backward="custom")),
    _gen("default", 1),
    _gen("default", 16),
    Job(("train_fps_default", "compile_train_default_s"),
        job_train("default", "train_fps_default")),
    Job(("train_fps_default_compact",),
        job_train("default", "train_fps_default_compact",
                  overrides={"audio_features": "compact"})),
    Job(("train_fps_thesis_b32_batched",),
        job_train("thesis", "train_fps_thesis_b32_batched", batched=True)),
    _profile("thesis", 1),
    _profile("thesis", 16),
    Job(("roofline_matvec_31mb_gbps", "roofline_matvec_256mb_gbps", "roofline_gemm_f32_gflops",
         "roofline_gemm_bf16_gflops"), job_roofline),
    Job(("train_thesis_roofline_share",), job_roofline_share,
        needs=("train_fps_thesis_b32", "roofline_gemm_f32_gflops")),
    # What bf16 matmul inputs would give (BENCHMARKS.md: the lever left), and what they
    # do to the bundled model's dance.
    Job(("bf16_gen_fps_thesis_b1",), job_gen("thesis", 1, bf16=True)),
    Job(("bf16_gen_fps_thesis_b16",), job_gen("thesis", 16, bf16=True)),
    Job(("bf16_ratio_gen_thesis_b16",), job_ratio("bf16_ratio_gen_thesis_b16",
                                                  "bf16_gen_fps_thesis_b16",
                                                  "peer_gen_fps_thesis_b16", 2.0),
        needs=("bf16_gen_fps_thesis_b16", "peer_gen_fps_thesis_b16")),
    Job(("bf16_train_fps_thesis_b32",),
        job_train("thesis", "bf16_train_fps_thesis_b32", bf16=True)),
    Job(("bf16_ratio_train_thesis_b32",), job_ratio("bf16_ratio_train_thesis_b32",
                                                    "bf16_train_fps_thesis_b32",
                                                    "peer_train_fps_thesis_b32", 2.0),
        needs=("bf16_train_fps_thesis_b32", "peer_train_fps_thesis_b32")),
    Job(("bf16_angle_diff_deg",), job_bf16_quality),
    Job(("precision_gen_thesis_b16_bf16_over_f32", "precision_gen_default_b1_bf16_over_f32",
         "precision_live_bf16_over_f32", "precision_auto_follows"), job_precision),
    Job(("cold_sample_first_s", "cold_sample_s"), job_cold_sample),
    Job(("sample_peak_mb",), job_sample_peak),
    Job(("sample_peak_hour_mb",), job_sample_peak_hour),
    Job(("prep_first_s", "prep_cached_s"), job_prep),
    Job(("live_rtf_b441", "live_latency_44k_ms", "live_rtf_b4096", "live_latency_ms",
         "live_paced_rtf"), job_live),
    Job(("live_memory_30min_growth_mb",), job_live_memory),
)
NAMES = tuple(n for job in JOBS for n in job.makes)


def select(only: str | None) -> list[Job]:
    """The jobs that make the figures named in ``only`` (comma-separated), and the jobs
    those read from; all jobs for None. ValueError names unknown names."""
    if not only:
        return list(JOBS)
    wanted = {w.strip() for w in only.split(",") if w.strip()}
    unknown = sorted(wanted - set(NAMES))
    if unknown:
        raise ValueError(f"unknown figure(s): {', '.join(unknown)}; see --list")
    need = set(wanted)
    for job in JOBS:
        if need & set(job.makes):
            need |= set(job.needs)
    return [job for job in JOBS if need & set(job.makes)]


def machine_line(opt: Options) -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:  # pragma: no cover - not Linux
        pass
    import jax

    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        load = None
    from dancejax.nn import precision

    flags = sorted(precision.cpu_flags_here() & {"avx2", "avx512f", "avx512_bf16",
                                                 "avx512_fp16", "amx_bf16", "amx_tile"})
    return figure("machine", opt.threads, "threads", cpu=cpu, cpu_count=os.cpu_count(),
                  cpu_flags=flags, native_bf16=precision.native_bf16(), loadavg=load,
                  python=platform.python_version(), jax=jax.__version__, frames=opt.frames,
                  repeats=opt.repeats, train_steps=opt.train_steps)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="dancejax benchmarks: JSON lines on stdout.")
    p.add_argument("--only", metavar="NAME[,NAME]", help="just these figures (see --list)")
    p.add_argument("--list", action="store_true", help="print the figure names and exit")
    p.add_argument("--frames", type=int, default=3000, help="frames per generation run")
    p.add_argument("--repeats", type=int, default=5, help="timed generation runs (median)")
    p.add_argument("--train-steps", type=int, default=5, help="timed training steps (median)")
    args = p.parse_args(argv)
    if args.list:
        for name in NAMES:
            print(name)
        return 0
    try:
        jobs = select(args.only)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import jax

    # The figures are of compiling, not of loading from someone's persistent cache.
    jax.config.update("jax_enable_compilation_cache", False)
    with tempfile.TemporaryDirectory(prefix="dancejax-bench-") as tmp:
        opt = Options(frames=args.frames, repeats=args.repeats, train_steps=args.train_steps,
                      threads=cpu_threads(), tmp=Path(tmp))
        machine = machine_line(opt)
        print(json.dumps(machine), flush=True)
        if machine["loadavg"] and machine["loadavg"][0] > 0.5 * opt.threads:
            log(f"warning: the machine is busy (load {machine['loadavg'][0]}); every figure "
                f"will be off, the peer's most (its OpenMP threads spin on shared cores)")
        for job in jobs:
            log(f"running {', '.join(job.makes)}")
            try:
                for line in job.run(opt):
                    opt.results[line["name"]] = line["value"]
                    print(json.dumps(line), flush=True)
            except Exception as e:  # noqa: BLE001 - one failed job must not hide the rest
                msg = " ".join(str(e).split())[:300]
                for name in job.makes:
                    print(json.dumps(figure(name, None, "", note=f"failed: {msg}")),
                          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
