"""Tests of dancejax.nn.checkpoint: save/restore bit for bit, incomplete saves, the Bundle
(meta, save, load), digests and every error path. A tiny model; one shared run of epochs
2, 4, 6."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from dancejax.nn import checkpoint as ck
from dancejax.training import checkpointer
from dancejax.nn import cell, unroll
from dancejax.nn.checkpoint import Bundle, CheckpointError
from dancejax.training.checkpointer import Checkpointer
from dancejax.core.config import get_config
from dancejax.nn.stats import Stats
from dancejax.motion.skeleton import Skeleton

A, J, G = 6, 3, 2
GENRES = ("salsa", "indian")
SKELETON = Skeleton(names=("Hips", "Spine", "Head"), parents=(-1, 0, 1),
                    offsets=((0, 0, 0), (0, 10, 0), (0, 8, 0)),
                    channels=(("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation",
                               "Xrotation"), ("Zrotation", "Xrotation", "Yrotation"),
                              ("Zrotation", "Xrotation", "Yrotation")),
                    end_sites=((2, (0.0, 3.0, 0.0)),))


def make_state(epoch: int) -> dict:
    """A small training state that differs per epoch: the tiny model's float32 params, an
    optax state, an int32 count, bfloat16 and NumPy leaves."""
    _, params = cell.init(CONFIG, jax.random.key(epoch))
    return {"params": params,
            "opt_state": optax.adam(1e-3).init(params),
            "half": jnp.linspace(0, 1, 5, dtype=jnp.bfloat16) * epoch,
            "host": np.arange(3, dtype=np.int32) + epoch,  # a NumPy leaf stays NumPy
            "step": jnp.int32(epoch * 10)}


def make_stats(**changes) -> Stats:
    rng = np.random.default_rng(0)
    stats = {"audio_mean": rng.normal(size=A).astype(np.float32),
             "audio_std": rng.uniform(0.1, 2, size=A).astype(np.float32),
             "root_mean": np.array([0.1, 90.0, -1 / 3], np.float32),
             "root_std": np.array([1e-3, 2.5, np.pi], np.float32),
             "seed_poses": rng.normal(size=(G, J, 4)).astype(np.float32)}
    return Stats(**{**stats, **changes})


CONFIG = get_config("tiny", audio_dim=A, num_joints=J, num_genres=G)


def make_bundle(epoch: int, **changes) -> Bundle:
    fields = dict(config=CONFIG, skeleton=SKELETON, stats=make_stats(), genres=GENRES,
                  info={"epoch": epoch, "data_digest": "abc"},
                  params=make_state(epoch)["params"])
    return Bundle(**{**fields, **changes})


def make_meta_for(epoch: int) -> dict:
    return make_bundle(epoch).meta()


def assert_trees_equal(got, want):
    got_leaves, got_def = jax.tree.flatten(got)
    want_leaves, want_def = jax.tree.flatten(want)
    assert got_def == want_def
    for g, w in zip(got_leaves, want_leaves):
        g, w = np.asarray(g), np.asarray(w)
        assert g.dtype == w.dtype and g.shape == w.shape
        assert g.tobytes() == w.tobytes()  # bit for bit (also for NaN payloads, -0.0)


def assert_leaves_equal(got_dict_tree, want):
    """Compare a metadata-driven restore (nested dicts/lists) by sorted key path."""
    def flat(tree):
        leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
        return [(np.asarray(x).dtype, np.asarray(x).tobytes()) for _, x in leaves]
    assert flat(got_dict_tree) == flat(jax.tree.map(np.asarray, want))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A workdir with epochs 2, 4, 6 saved by one Checkpointer."""
    workdir = tmp_path_factory.mktemp("run") / "work"
    with Checkpointer(workdir) as c:
        for epoch in (2, 4, 6):
            c.save(epoch, make_state(epoch), make_meta_for(epoch))
    return workdir


# --- Checkpointer ------------------------------------------------------------------------


def test_epochs_latest_and_layout(run):
    with Checkpointer(run) as c:
        assert c.epochs() == [2, 4, 6]
        assert c.latest() == 6
        step = c.step_dir(4)
        assert step == run / "checkpoints" / "4"
    # one step directory alone holds arrays, meta and the commit marker
    assert (step / "state").is_dir() and (step / "meta" / "meta.json").is_file()
    assert (step / "commit_success.txt").is_file()
    assert json.loads((step / "meta" / "meta.json").read_text())["info"]["epoch"] == 4
    assert not list(run.rglob("*.pkl")) and not list(run.rglob("*.pickle"))


@pytest.mark.parametrize("epoch", [2, 4, 6])
def test_restore_bit_for_bit_concrete_target(run, epoch):
    want = make_state(epoch)
    with Checkpointer(run) as c:
        state, meta = c.restore(epoch, make_state(0))  # any values, same structure
    assert_trees_equal(state, want)
    assert isinstance(state["opt_state"][0], optax.ScaleByAdamState)
    assert isinstance(state["host"], np.ndarray)
    assert meta == make_meta_for(epoch)


def test_restore_abstract_target(run):
    want = make_state(4)
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), want)
    with Checkpointer(run) as c:
        state, _ = c.restore(4, abstract)
        untyped, _ = c.restore(4)  # no target: Orbax metadata decides
    assert_trees_equal(state, want)
    assert state["half"].dtype == jnp.bfloat16
    assert_leaves_equal(untyped, want)


def test_restore_missing_epoch_lists_available(run):
    with Checkpointer(run) as c, pytest.raises(CheckpointError) as e:
        c.restore(5, make_state(0))
    msg = str(e.value)
    assert str(run / "checkpoints" / "5") in msg and "2, 4, 6" in msg and "\n" not in msg


def test_restore_structure_mismatch_is_checkpoint_error(run):
    with Checkpointer(run) as c, pytest.raises(CheckpointError, match="restore failed"):
        c.restore(2, {"params": {"other": jnp.zeros(3)}})


def test_save_existing_epoch_and_bad_meta_refused(tmp_path):
    with Checkpointer(tmp_path / "w") as c:
        c.save(1, {"x": jnp.ones(2)}, make_meta_for(1))
        with pytest.raises(CheckpointError, match="exists already"):
            c.save(1, {"x": jnp.ones(2)}, make_meta_for(1))
        with pytest.raises(CheckpointError, match="missing key"):
            c.save(2, {"x": jnp.ones(2)}, {"config": {}})
        # an older epoch after a newer one is saved, not silently skipped as Orbax would
        c.save(0, {"x": jnp.zeros(2)}, make_meta_for(0))
        assert c.epochs() == [0, 1]


def copy_run(run: Path, dest: Path) -> Path:
    shutil.copytree(run, dest, symlinks=True)
    return dest


def fake_interrupted_save(root: Path, epoch: int, like: int) -> None:
    """What Orbax 0.12 leaves after SIGKILL mid-save: a '<epoch>.orbax-checkpoint-tmp'
    folder without the commit marker, and (worse case) a final-named folder without it."""
    tmp = root / f"{epoch}{ck.TMP_SUFFIX}"
    shutil.copytree(root / str(like), tmp)
    (tmp / "commit_success.txt").unlink()
    half = root / str(epoch + 2)
    (half / "state").mkdir(parents=True)
    (half / "meta").mkdir()


def test_incomplete_checkpoints_are_never_listed_or_chosen(run, tmp_path):
    work = copy_run(run, tmp_path / "work")
    root = work / "checkpoints"
    fake_interrupted_save(root, 8, like=6)
    assert ck.TMP_SUFFIX == ".orbax-checkpoint-tmp"
    with Checkpointer(work) as c:
        assert c.epochs() == [2, 4, 6]
        assert c.latest() == 6
        with pytest.raises(CheckpointError, match="available epochs: 2, 4, 6"):
            c.restore(8, make_state(0))
        with pytest.raises(CheckpointError, match="incomplete"):
            c.save(10, make_state(10), make_meta_for(10))
        # saving the killed epoch again replaces Orbax's stale tmp folder
        c.save(8, make_state(8), make_meta_for(8))
        assert c.epochs() == [2, 4, 6, 8]
    assert Bundle.load(work).info["epoch"] == 8
    for bad in (root / f"8{ck.TMP_SUFFIX}x", root / "10"):
        bad.mkdir(exist_ok=True)
        with pytest.raises(CheckpointError, match="incomplete") as e:
            Bundle.load(bad)
        assert str(bad) in str(e.value)


def test_relative_workdir_is_absolutised(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with Checkpointer("rel/work") as c:
        assert c.directory.is_absolute()
        c.save(3, {"w": jnp.arange(4.0)}, make_meta_for(3))
        assert c.epochs() == [3]
    with Checkpointer("rel/work") as c:
        tree, _ = c.restore(3)
    np.testing.assert_array_equal(tree["w"], np.arange(4.0, dtype=np.float32))
    assert (tmp_path / "rel" / "work" / "checkpoints" / "3" / "commit_success.txt").is_file()


# --- the Bundle: meta ------------------------------------------------------------------


def test_meta_round_trip_through_json():
    bundle = make_bundle(7)
    again = Bundle.from_meta(json.loads(json.dumps(bundle.meta(), allow_nan=False)))
    assert again.config == CONFIG and again.skeleton == SKELETON and again.genres == GENRES
    assert again.info == bundle.info and again.params is None
    for name in ck.STATS_KEYS:
        got, want = getattr(again.stats, name), getattr(bundle.stats, name)
        assert got.dtype == np.float32 and got.tobytes() == want.tobytes()


def test_meta_saved_before_added_keys_loads_with_their_old_values():
    """A checkpoint written before a config key existed (the bundled model of the first
    release) loads, with the value that reproduces how it was trained."""
    from dancejax.core.config import ADDED_KEYS

    bundle = make_bundle(0, config=CONFIG.replace(genre_balance=True, augment_turn=True))
    meta = json.loads(json.dumps(bundle.meta()))
    for key in ADDED_KEYS:
        meta["config"].pop(key)
    config = Bundle.from_meta(meta).config
    assert config.genre_balance is False and config.augment_turn is False
    assert config.genre_conditioning == "input" and config.cross_genre == 0.0
    assert config == CONFIG.replace(**ADDED_KEYS)


def test_bundle_loaded_from_checkpoint_equals_saved(run):
    bundle = Bundle.load(run / "checkpoints" / "2")
    assert bundle.config == CONFIG and bundle.genres == GENRES and bundle.skeleton == SKELETON
    assert bundle.info["epoch"] == 2 and bundle.path == run / "checkpoints" / "2"
    for name in ck.STATS_KEYS:
        np.testing.assert_array_equal(getattr(bundle.stats, name),
                                      getattr(make_stats(), name))
    assert_trees_equal(bundle.params, make_state(2)["params"])  # the model's own structure
    poses, _ = unroll.unroll_poses(bundle.model(), jnp.zeros((1, 3, A)), jnp.tile(jnp.eye(4)[0],
                                                                                  (1, J, 1)),
                              genre=None, deterministic=True)
    assert poses.shape == (1, 3, J, 4)


@pytest.mark.parametrize("mutate, match", [
    (lambda m: m.pop("stats"), "missing key"),
    (lambda m: m.update(extra=1), "unknown key"),
    (lambda m: m.update(genres="salsa"), "genres"),
    (lambda m: m.update(genres=["salsa", "salsa"]), "genres"),
    (lambda m: m.update(skeleton=[1]), "skeleton"),
    (lambda m: m["skeleton"].update(parents=[-1, 0, 5]), "bad skeleton"),
    (lambda m: m["skeleton"].update(names=["a", "b"]), "bad skeleton"),
    (lambda m: m.update(info=3), "info"),
    (lambda m: m["stats"].pop("root_std"), "missing key"),
    (lambda m: m["stats"].update(root_mean=[1.0, 2.0]), "root_mean"),
    (lambda m: m["stats"].update(audio_mean=["a"] * A), "audio_mean"),
    (lambda m: m["stats"].update(seed_poses=[[1.0], [1.0, 2.0]]), "seed_poses"),
    (lambda m: m["config"].update(bogus=1), "unknown config key"),
    (lambda m: m["config"].update(audio_dim=A + 1), "audio_mean"),
    (lambda m: m["config"].update(num_joints=J + 1), "skeleton has 3 joints"),
    (lambda m: m.update(config="x"), "config"),
])
def test_from_meta_rejects(mutate, match):
    meta = make_meta_for(1)
    mutate(meta)
    with pytest.raises(CheckpointError, match=match):
        Bundle.from_meta(meta)


def test_meta_rejects_bad_input():
    with pytest.raises(CheckpointError, match="not JSON-ready"):
        make_bundle(0, info={"x": object()}).meta()
    with pytest.raises(CheckpointError, match="not JSON-ready"):
        make_bundle(0, stats=make_stats(root_std=np.full(3, np.nan))).meta()
    with pytest.raises(CheckpointError, match="float32"):
        make_bundle(0, stats=make_stats(root_std=np.ones(3, np.int32))).meta()
    with pytest.raises(CheckpointError, match="Config"):
        make_bundle(0, config={"lr": 1}).meta()


# --- the Bundle: save and load ------------------------------------------------------------


def test_save_load_round_trip_and_overwrite(tmp_path):
    bundle = make_bundle(3)
    out = bundle.save(tmp_path / "bundle")
    assert out == tmp_path / "bundle" and (out / "params").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]  # no temp left over
    back = Bundle.load(out)
    assert back.meta() == bundle.meta()
    assert_trees_equal(jax.tree.map(np.asarray, back.params),
                       jax.tree.map(np.asarray, bundle.params))
    assert checkpointer.params_digest(back.params) == checkpointer.params_digest(bundle.params)

    with pytest.raises(CheckpointError, match="overwrite=True") as e:
        bundle.save(out)
    assert str(out) in str(e.value)
    new = bundle.replace(params=jax.tree.map(lambda x: x + 1, bundle.params))
    new.save(out, overwrite=True)
    assert (checkpointer.params_digest(Bundle.load(out).params)
            == checkpointer.params_digest(new.params))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]

    other = tmp_path / "not-a-checkpoint"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(CheckpointError, match="not a dancejax checkpoint"):
        bundle.save(other, overwrite=True)
    assert (other / "notes.txt").read_text() == "keep me"
    (tmp_path / "empty").mkdir()
    bundle.save(tmp_path / "empty")  # an empty folder may be filled
    with pytest.raises(CheckpointError, match="no parameters"):
        bundle.replace(params=None).save(tmp_path / "none")


def test_export_records_its_source_not_this_machine(run, tmp_path):
    out = Bundle.load(os.path.relpath(run)).export(tmp_path / "m")
    info = Bundle.load(out).info
    assert info["exported_from"] == os.path.relpath(run) and info["epoch"] == 6


def test_load_step_dir_checkpoints_folder_and_workdir(run):
    root = run / "checkpoints"
    b4 = Bundle.load(root / "4")
    assert b4.info["epoch"] == 4
    assert (checkpointer.params_digest(b4.params)
            == checkpointer.params_digest(make_state(4)["params"]))
    for where in (run, root, os.path.relpath(run)):
        bundle = Bundle.load(where)
        assert bundle.info["epoch"] == 6
        assert (checkpointer.params_digest(bundle.params)
                == checkpointer.params_digest(make_state(6)["params"]))


def test_load_arrays_of_another_model_names_the_parameter(tmp_path):
    other = make_bundle(1, params=cell.init(CONFIG.replace(lstm_a_size=8),
                                             jax.random.key(0))[1])
    other.save(tmp_path / "m")  # the meta says lstm_a_size 16: refused when read
    with pytest.raises(CheckpointError, match="(?s)lstm_a.*has shape.*another model") as e:
        Bundle.load(tmp_path / "m")
    assert str(tmp_path / "m") in str(e.value)
    params = dict(make_state(1)["params"])
    params.pop("head")
    make_bundle(1, params=params).save(tmp_path / "n")
    with pytest.raises(CheckpointError, match="head.* is missing"):
        Bundle.load(tmp_path / "n")
    bad = jax.tree.map(lambda x: x * np.nan, make_state(1)["params"])
    make_bundle(1, params=bad).save(tmp_path / "nan")
    with pytest.raises(CheckpointError, match="non-finite"):
        Bundle.load(tmp_path / "nan")


def test_load_errors_name_the_path(tmp_path, run):
    missing = tmp_path / "nope"
    empty = tmp_path / "empty"
    empty.mkdir()
    empty_root = tmp_path / "w" / "checkpoints"
    empty_root.mkdir(parents=True)
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    for path, match in [(missing, "no such"), (empty, "not a checkpoint"),
                        (empty_root, "no complete checkpoint"),
                        (tmp_path / "w", "no complete checkpoint"),
                        (a_file, "not a checkpoint")]:
        with pytest.raises(CheckpointError, match=match) as e:
            Bundle.load(path)
        assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_load_corrupt_or_invalid_meta(tmp_path, run):
    step = copy_run(run / "checkpoints" / "2", tmp_path / "2")
    meta_file = step / "meta" / "meta.json"
    good = meta_file.read_text()

    meta_file.write_text(good[: len(good) // 2])  # truncated JSON
    with pytest.raises(CheckpointError, match="not valid JSON") as e:
        Bundle.load(step)
    assert str(meta_file) in str(e.value)

    bad = json.loads(good)
    bad["config"]["no_such_key"] = 1
    meta_file.write_text(json.dumps(bad))
    with pytest.raises(CheckpointError, match="unknown config key.*no_such_key") as e:
        Bundle.load(step)
    assert str(meta_file) in str(e.value)

    bad = json.loads(good)
    bad["config"]["lr"] = "fast"
    meta_file.write_text(json.dumps(bad))
    with pytest.raises(CheckpointError, match="'lr'"):
        Bundle.load(step)

    meta_file.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(CheckpointError, match="unreadable"):
        Bundle.load(step)

    meta_file.unlink()
    with pytest.raises(CheckpointError, match="missing") as e:
        Bundle.load(step)
    assert str(meta_file) in str(e.value)


def test_load_damaged_arrays_is_checkpoint_error(tmp_path, run):
    step = copy_run(run / "checkpoints" / "2", tmp_path / "2")
    shutil.rmtree(step / "state")
    (step / "state").mkdir()
    with pytest.raises(CheckpointError, match="cannot read arrays") as e:
        Bundle.load(step)
    assert str(step / "state") in str(e.value)


# --- params_digest --------------------------------------------------------------------------


def test_params_digest():
    p = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": {"c": np.int32(3)}}
    d = checkpointer.params_digest(p)
    assert len(d) == 64 and d == checkpointer.params_digest(jax.tree.map(jnp.asarray, p))
    assert checkpointer.params_digest({"b": {"c": np.int32(3)},
                                       "a": p["a"]}) == d  # insertion order
    bumped = p["a"].copy()
    bumped[1, 2] = np.nextafter(bumped[1, 2], np.float32(np.inf))  # one ulp
    assert checkpointer.params_digest({**p, "a": bumped}) != d
    assert checkpointer.params_digest({**p, "a": p["a"].astype(np.float64)}) != d  # dtype counts
    assert checkpointer.params_digest({**p, "a": p["a"].reshape(3, 2)}) != d  # shape counts
    assert checkpointer.params_digest({"x": p["a"], "b": p["b"]}) != d  # key paths count
    big_endian = p["a"].astype(">f4")
    assert checkpointer.params_digest({**p, "a": big_endian}) == d  # bytes are little-endian


_KILLED_MID_SAVE = """
import os, signal, sys
import jax.numpy as jnp
from orbax.checkpoint._src.path import atomicity
from dancejax.training.checkpointer import Checkpointer
sys.path.insert(0, {tests!r})
from test_checkpoint import make_meta_for, make_state

c = Checkpointer({work!r})
c.save(2, make_state(2), make_meta_for(2))

async def killed(self, *a, **k):  # SIGKILL just before Orbax's commit (marker + rename)
    os.kill(os.getpid(), signal.SIGKILL)

atomicity.AtomicRenameTemporaryPath.finalize = killed
c.save(4, {{"w": jnp.zeros(3)}}, make_meta_for(4))
"""


def test_real_sigkill_mid_save_leaves_nothing_listed(tmp_path):
    import subprocess
    import sys
    work = tmp_path / "work"
    code = _KILLED_MID_SAVE.format(tests=str(Path(__file__).parent), work=str(work))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    names = sorted(p.name for p in (work / "checkpoints").iterdir())
    assert names == ["2", f"4{ck.TMP_SUFFIX}"]  # what Orbax 0.12 really leaves
    with Checkpointer(work) as c:
        assert c.epochs() == [2] and c.latest() == 2
    assert Bundle.load(work).info["epoch"] == 2


def test_bundle_carries_its_recognizer(tmp_path):
    from dancejax.core import classify
    from dancejax.audio import recognizer

    d = recognizer.FEATURE_DIM
    rng = np.random.default_rng(0)
    clf = classify.Classifier(mean=rng.normal(size=d), std=rng.uniform(0.5, 2, size=d),
                              weights=rng.normal(size=(d, G)), bias=rng.normal(size=G))
    rec = recognizer.Recognizer(GENRES, clf, {"songs": 4})
    out = make_bundle(1, recognizer=rec).save(tmp_path / "m")
    back = Bundle.load(out).recognizer
    assert back.genres == GENRES and back.info == {"songs": 4}
    for name in ("mean", "std", "weights", "bias"):
        assert getattr(back.classifier, name).tobytes() == getattr(clf, name).tobytes()
    assert Bundle.load(tmp_path / "m").meta() == make_bundle(1, recognizer=rec).meta()
    assert make_bundle(1).meta().get("recognizer") is None  # older checkpoints: none
    meta = make_bundle(1, recognizer=rec).meta()
    meta["recognizer"]["genres"] = ["salsa", "tango"]
    with pytest.raises(CheckpointError, match="recognizer: its genres"):
        Bundle.from_meta(meta)
    meta["recognizer"].pop("classifier")
    with pytest.raises(CheckpointError, match="meta recognizer"):
        Bundle.from_meta(meta)
