"""dancejax: learn to dance from music, in pure functional JAX.

The public API, in a few lines (the bundled model needs no path)::

    import dancejax

    motion = dancejax.dance("song.ogg", genre="salsa", seed=0)   # a dancejax.Motion
    dancejax.bvh.write(motion, "dance.bvh")                    # and bvh.read(path)
    on_rig = dancejax.dance("song.ogg", rig="character.glb")     # on any humanoid rig
    dancejax.retarget_file("dance.bvh", "character.glb", "dance.glb")

    model = dancejax.load_model()              # a Bundle; load_model("runs/mine") for yours
    dancer = dancejax.Dancer(model, genre="salsa")   # live: dancer.feed(block, sr=44100)

Every name is imported when first asked for, so ``import dancejax`` alone is light (no
JAX); ``dancejax.__all__`` lists them.

Conventions, stated once for the whole package:

* Quaternions are ``wxyz`` (scalar first), shape ``(..., 4)``, unit norm.
* Euler angles are in degrees and exist only at the BVH boundary; an Euler order
  string such as ``"ZXY"`` means intrinsic rotations in that order, R = Rz @ Rx @ Ry,
  exactly as a BVH joint whose channels read ``Zrotation Xrotation Yrotation``.
* Lengths are in the skeleton's own units, Y up, as in its BVH files; a glTF file is in
  metres, taking those units for centimetres (:data:`dancejax.formats.gltf.UNIT_SCALE`).
* Motion is 30 frames per second inside the model; time is the leading axis of a clip
  (``(F, ...)``) and the second axis of a batch (``(B, T, ...)``).

The sub-packages, bottom to top (each imports only those before it; README.md, "The
house"): ``core``, ``motion``, ``formats``, ``audio``, ``nn``, ``corpus``, ``dancing``,
``training``, ``evaluate``, ``apps``. ``python -m dancejax COMMAND`` runs the commands.
"""

__version__ = "0.1.0"

# name -> (module, attribute; None: the module itself), imported on first use.
_LAZY = {
    "Bundle": ("dancejax.nn.checkpoint", "Bundle"),
    "Dancer": ("dancejax.dancing.dancer", "Dancer"),
    "Motion": ("dancejax.motion.bvh", "Motion"),
    "bundled_model": ("dancejax.nn.checkpoint", "bundled_model"),
    "bvh": ("dancejax.motion.bvh", None),
    "dance": ("dancejax.dancing.sampling", "dance"),
    "retarget": ("dancejax.motion.retarget", None),
    "retarget_file": ("dancejax.formats.files", "retarget_file"),
}

__all__ = ["Bundle", "Dancer", "Motion", "__version__", "bundled_model", "bvh", "dance",
           "load_model", "retarget", "retarget_file"]


def load_model(path=None):
    """The trained model at ``path`` (an exported model, a run's workdir or checkpoint;
    None: the bundled model) as a :class:`dancejax.nn.checkpoint.Bundle`."""
    from dancejax.nn.checkpoint import Bundle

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
