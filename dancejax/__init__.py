"""dancejax: learn to dance from music, in pure functional JAX.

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
house"): ``core``, ``motion``, ``formats``, ``audio``, ``nn``, ``corpus``, ``dance``,
``training``, ``evaluate``, ``apps``. ``python -m dancejax COMMAND`` runs the commands.
"""

__version__ = "0.1.0"

__all__ = ["Dancer"]


def __getattr__(name: str):
    """``dancejax.Dancer`` (:class:`dancejax.dance.dancer.Dancer`), imported when first asked
    for, so that ``import dancejax`` alone stays light (no JAX)."""
    if name == "Dancer":
        from dancejax.dance.dancer import Dancer

        return Dancer
    raise AttributeError(f"module 'dancejax' has no attribute {name!r}")
