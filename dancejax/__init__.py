"""dancejax: learn to dance from music, in pure functional JAX.

The public API, in a few lines (the bundled model needs no path)::

    import dancejax

    motion = dancejax.dance("song.ogg", genre="salsa", seed=0)   # a dancejax.Motion
    dancejax.bvh.write(motion, "dance.bvh")                    # and bvh.read(path)
    on_rig = dancejax.dance("song.ogg", rig="character.glb")     # on any humanoid rig
    dancejax.retarget.retarget_file("dance.bvh", "character.glb", "dance.glb")

    model = dancejax.load_model()              # a Bundle; load_model("runs/mine") for yours
    dancer = dancejax.Dancer(model, genre="salsa")   # live: dancer.feed(block, sr=44100)

Every name is imported when first asked for, so ``import dancejax`` alone is light (no
JAX); ``dancejax.__all__`` lists them.

Conventions, stated once for the whole package:

* Quaternions are ``wxyz`` (scalar first), shape ``(..., 4)``, unit norm.
* Euler angles are in degrees and exist only at the BVH boundary; an Euler order
  string such as ``"ZXY"`` means intrinsic rotations in that order, R = Rz @ Rx @ Ry,
  exactly as a BVH joint whose channels read ``Zrotation Xrotation Yrotation``.
* Motion is 30 frames per second inside the model; time is the leading axis of a clip
  (``(F, ...)``) and the second axis of a batch (``(B, T, ...)``).
"""

__version__ = "0.1.0"

# name -> (module, attribute; None: the module itself), imported on first use.
_LAZY = {
    "Bundle": ("dancejax.checkpoint", "Bundle"),
    "Dancer": ("dancejax.dancer", "Dancer"),
    "Motion": ("dancejax.bvh", "Motion"),
    "bundled_model": ("dancejax.checkpoint", "bundled_model"),
    "bvh": ("dancejax.bvh", None),
    "dance": ("dancejax.sample_lib", "dance"),
    "retarget": ("dancejax.retarget", None),
}

__all__ = ["Bundle", "Dancer", "Motion", "__version__", "bundled_model", "bvh", "dance",
           "load_model", "retarget"]


def load_model(path=None):
    """The trained model at ``path`` (an exported model, a run's workdir or checkpoint;
    None: the bundled model) as a :class:`dancejax.checkpoint.Bundle`."""
    from dancejax.checkpoint import Bundle

    return Bundle.load(path)


def __getattr__(name: str):
    """The names of :data:`_LAZY`, imported when first asked for (``import dancejax`` alone
    stays light)."""
    if name not in _LAZY:
        raise AttributeError(f"module 'dancejax' has no attribute {name!r}")
    import importlib

    module, attribute = _LAZY[name]
    found = importlib.import_module(module)
    return found if attribute is None else getattr(found, attribute)


def __dir__():
    return sorted(set(globals()) | set(__all__))
