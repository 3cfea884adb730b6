"""Make the example characters (examples/character.bvh, examples/character.glb) from the
corpus's CMU skeleton: Mixamo's joint names, an A-pose rest, legs 20% longer and arms 15%
shorter than the capture's, in metres (the .glb: a skinned body mesh, as dancejax writes).

    python examples/make_characters.py        # rewrites both files

The skeleton's proportions are those of CMU Motion Capture subject 60 (data/ATTRIBUTION.md),
reshaped; the files are free to use like the rest of the corpus.
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

import rigs  # noqa: E402  (tests/rigs.py: the rig builders the retarget tests use)

from dancejax.motion import bvh
from dancejax.formats import gltf  # noqa: E402


def main() -> None:
    clip = bvh.read(HERE.parent / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz")
    skel, start, zero = rigs.rest_rig(clip)
    skel, names = rigs.renamed(skel, "mixamo")
    skel = rigs.scaled(rigs.a_pose_by_offsets(skel, names, 40.0), names, 1.2, 0.85, 0.01)
    start = start * 0.01
    start[[0, 2]] = 0.0  # standing at the origin
    motion = rigs.as_motion(skel, start, zero)
    bvh.write(motion, HERE / "character.bvh", overwrite=True)
    gltf.write_glb(motion, HERE / "character.glb", overwrite=True, unit_scale=1.0)
    print("wrote examples/character.bvh and examples/character.glb")


if __name__ == "__main__":
    main()
