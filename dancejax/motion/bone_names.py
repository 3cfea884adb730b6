"""Bone names: which body part a rig's bone is, read in the naming convention that the
rig's names as a whole follow.

A role word means different bones in different conventions: ``shoulder`` is the clavicle
in Blender's, Mixamo's and VRM's names but the upper arm in SMPL's (whose ``collar`` is
the clavicle, ``hip`` the thigh and ``foot`` the toes); Mixamo's ``Leg`` is the shin and
its ``Arm`` the upper arm. So every name is read with one convention's table, the one
that recognises most of the rig's bones (:func:`detect`); a word that convention does not
know is read by the others when they all agree on it (:func:`role_of`).

A name is read as (:func:`parse`): its namespace cut (``mixamorig:``), a known prefix
stripped (``DEF-``, ``ORG-``, ``CC_Base_``, ``J_Bip_C_``, ``Bip01 ``, ``m_avg_``, ...), a
trailing index dropped (``spine.001``, ``Spine1``, ``neck_01``, ``upperarm01``,
``toe1-1``), the side taken (``Left``/``Right``, ``l``/``r`` before a capital, ``L_``,
``_l``, ``.L``, ``Bip01 L ``), then lower case without separators: ``"DEF-upper_arm.L.001"``
-> side ``l``, word ``upperarm``, index 1.

Several bones with one role on one side are one segment split in halves (Rigify's
``upper_arm.L`` / ``upper_arm.L.001``, Daz's ``lShldrBend`` / ``lShldrTwist``,
MakeHuman's ``upperarm01.L`` / ``upperarm02.L``): the top one is the segment's bone.
Pure Python: no arrays, no jax.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import NamedTuple

__all__ = ["CENTRE", "CONVENTIONS", "Convention", "HEAD_PARTS", "Parsed", "ROLES", "SIDED",
           "detect", "head_part", "parse", "plain", "role_of"]

SIDED = ("clavicle", "upper_arm", "forearm", "hand", "thigh", "shin", "foot", "toe")
CENTRE = ("hips", "spine", "neck", "head")
ROLES = CENTRE + SIDED

# Words of the bones a head carries (the head is not its face): a chain above the neck
# stops before the first of them.
HEAD_PARTS = ("face", "facial", "jaw", "eye", "ear", "teeth", "tongue", "brow", "lip", "nose",
              "cheek", "chin", "forehead", "lid", "mouth", "hair")


class Convention(NamedTuple):
    """One naming convention: its ``name`` and ``title``, ``examples`` of its bones'
    names, ``words`` per role (the words as :func:`parse` leaves them;
    a sided role's word only names a bone that has a side, a centre role's only one that
    has none), ``marks`` the prefixes only it uses (they break ties), ``others`` words it
    uses for bones that are no role (SMPL's ``left_hand``: the fingers)."""

    name: str
    title: str
    examples: str
    words: dict[str, tuple[str, ...]]
    marks: tuple[str, ...] = ()
    others: tuple[str, ...] = ()


def _c(name, title, marks=(), others=(), **words) -> Convention:
    missing = set(ROLES) - set(words)
    assert not missing, (name, missing)
    title, examples = title.split(" (", 1)
    return Convention(name, title, examples.rstrip(")"), {r: tuple(words[r]) for r in ROLES},
                      tuple(marks), tuple(others))


# The vocabulary: per convention its words for the clavicle, upper arm, forearm, hand,
# thigh, shin, foot, toe, spine, neck and head (and the hips), as its own bones are named.
CONVENTIONS: tuple[Convention, ...] = (
    _c("mixamo", "Mixamo (mixamorig:LeftArm; also CMU's ASF conversions: LowerBack, "
       "LHipJoint)", marks=("mixamorig",),
       hips=["hips"], spine=["spine", "lowerback"], neck=["neck"], head=["head"],
       clavicle=["shoulder"], upper_arm=["arm"], forearm=["forearm"], hand=["hand"],
       thigh=["upleg"], shin=["leg"], foot=["foot"], toe=["toebase", "toe"]),
    _c("blender", "Blender / Rigify (shoulder.L, upper_arm.L, DEF-forearm.L.001, ORG-shin.L)",
       marks=("def", "org"),
       hips=["hips", "pelvis"], spine=["spine", "chest"], neck=["neck"], head=["head"],
       clavicle=["shoulder"], upper_arm=["upperarm"], forearm=["forearm"], hand=["hand"],
       thigh=["thigh"], shin=["shin"], foot=["foot"], toe=["toe"]),
    _c("unreal", "Unreal (clavicle_l, upperarm_l, lowerarm_l, calf_l, ball_l, spine_01)",
       hips=["pelvis"], spine=["spine"], neck=["neck"], head=["head"],
       clavicle=["clavicle"], upper_arm=["upperarm"], forearm=["lowerarm"], hand=["hand"],
       thigh=["thigh"], shin=["calf"], foot=["foot"], toe=["ball"]),
    _c("cmu", "CMU (the corpus's BVH, in Poser's names: hip, abdomen, chest, lCollar, lShldr, "
       "lForeArm, lThigh, lShin)",
       hips=["hip"], spine=["abdomen", "chest"], neck=["neck"], head=["head"],
       clavicle=["collar"], upper_arm=["shldr"], forearm=["forearm"], hand=["hand"],
       thigh=["thigh"], shin=["shin"], foot=["foot"], toe=["toe"]),
    _c("smpl", "SMPL / SMPL-X (left_collar, left_shoulder = the upper arm, left_elbow, "
       "left_wrist, left_hip = the thigh, left_knee, left_ankle, left_foot = the toes)",
       marks=("m_avg", "f_avg", "smpl"), others=("hand",),
       hips=["pelvis"], spine=["spine"], neck=["neck"], head=["head"],
       clavicle=["collar"], upper_arm=["shoulder"], forearm=["elbow"], hand=["wrist"],
       thigh=["hip"], shin=["knee"], foot=["ankle"], toe=["foot"]),
    _c("biped", "3ds Max Biped (Bip01 L Clavicle, Bip01 L UpperArm, Bip01 L Calf, "
       "Bip01 L Toe0)", marks=("bip01", "bip001"),
       hips=["pelvis"], spine=["spine"], neck=["neck"], head=["head"],
       clavicle=["clavicle"], upper_arm=["upperarm"], forearm=["forearm"], hand=["hand"],
       thigh=["thigh"], shin=["calf"], foot=["foot"], toe=["toe"]),
    _c("vrm", "VRM humanoid / VRoid (leftShoulder = the clavicle, leftUpperArm, "
       "leftLowerArm, leftUpperLeg, leftLowerLeg, leftToes, upperChest; J_Bip_L_UpperArm)",
       marks=("j_bip",),
       hips=["hips"], spine=["spine", "chest", "upperchest"], neck=["neck"], head=["head"],
       clavicle=["shoulder"], upper_arm=["upperarm"], forearm=["lowerarm"], hand=["hand"],
       thigh=["upperleg"], shin=["lowerleg"], foot=["foot"], toe=["toes", "toebase"]),
    _c("daz", "Daz Genesis (lCollar, lShldrBend/lShldrTwist, lForearmBend/lForearmTwist, "
       "lThighBend/lThighTwist, lShin, abdomenLower, chestUpper, neckLower/neckUpper)",
       others=("pelvis",),
       hips=["hip"], spine=["abdomenlower", "abdomenupper", "chestlower", "chestupper",
                            "abdomen", "chest"],
       neck=["necklower", "neckupper", "neck"], head=["head"],
       clavicle=["collar"], upper_arm=["shldrbend", "shldrtwist", "shldr"],
       forearm=["forearmbend", "forearmtwist", "forearm"], hand=["hand"],
       thigh=["thighbend", "thightwist", "thigh"], shin=["shin"], foot=["foot"],
       toe=["toe"]),
    _c("cc", "Character Creator (CC_Base_L_Clavicle, CC_Base_L_Upperarm, CC_Base_L_Calf, "
       "CC_Base_L_ToeBase, CC_Base_Waist, CC_Base_NeckTwist01)", marks=("cc_base",),
       others=("pelvis",),
       hips=["hip"], spine=["waist", "spine"], neck=["necktwist", "neck"], head=["head"],
       clavicle=["clavicle"], upper_arm=["upperarm"], forearm=["forearm"], hand=["hand"],
       thigh=["thigh"], shin=["calf"], foot=["foot"], toe=["toebase"]),
    _c("makehuman", "MakeHuman (clavicle.L, upperarm01.L/02, lowerarm01.L/02, wrist.L, "
       "upperleg01.L/02, lowerleg01.L/02, toe1-1.L, spine05..01, neck01..03, root)",
       others=("shoulder", "pelvis"),
       hips=["root"], spine=["spine"], neck=["neck"], head=["head"],
       clavicle=["clavicle"], upper_arm=["upperarm"], forearm=["lowerarm"], hand=["wrist"],
       thigh=["upperleg"], shin=["lowerleg"], foot=["foot"], toe=["toe"]),
)

# Namespace-like prefixes, longest first (lower case; a separator after them is dropped).
_PREFIXES = ("mixamorig", "j_bip_c_", "j_bip_", "j_adj_", "j_sec_", "cc_base_", "bip001",
             "bip01", "m_avg_", "f_avg_", "smpl_", "def-", "org-", "mch-")
_INDEX = re.compile(r"[._\-\s]*\d+(?:[._\-]\d+)*$")
_SEP = re.compile(r"[\s_.\-]+")
_SIDE_WORD = re.compile(r"^([lL]eft|[rR]ight|LEFT|RIGHT)(?=.)|(?:(?<=[a-z0-9])(Left|Right)"
                        r"|[\s_.\-]([lL]eft|[rR]ight|LEFT|RIGHT))$")
_SIDE_CAMEL = re.compile(r"^(?:([lr])(?=[A-Z])|([LR])(?=[A-Z][a-z]))")
_SIDE_PREFIX = re.compile(r"^([lLrR])[\s_.\-]+(?=.)")
_SIDE_SUFFIX = re.compile(r"(?<=.)[\s_.\-]+([lLrR])$")


class Parsed(NamedTuple):
    """A bone's name read: ``side`` ``"l"``/``"r"``/None, ``word`` (lower case, no
    separators), ``index`` (its trailing number, 0 without), ``prefix`` (the stripped
    one, lower case, ``""`` without)."""

    side: str | None
    word: str
    index: int
    prefix: str


def _index(n: str) -> tuple[str, int]:
    m = _INDEX.search(n)
    if not m or m.start() == 0:
        return n, 0
    digits = re.findall(r"\d+", m.group())
    return n[:m.start()], int(digits[0])


def parse(name: str) -> Parsed:
    """``"mixamorig:LeftForeArm"`` -> ``Parsed("l", "forearm", 0, "mixamorig")``;
    ``"DEF-upper_arm.L.001"`` -> ``("l", "upperarm", 1, "def")``; ``"Bip01 L Toe0"`` ->
    ``("l", "toe", 0, "bip01")``; ``"spine_03"`` -> ``(None, "spine", 3, "")``."""
    n = re.split(r"[:|]", name)[-1]
    prefix = ""
    low = n.lower()
    if ":" in name and name.lower().startswith("mixamorig"):
        prefix = "mixamorig"
    for p in _PREFIXES:
        if low.startswith(p) and len(n) > len(p):
            prefix = p.rstrip("_- ")
            n = n[len(p):].lstrip("_-: .")
            break
    n, index = _index(n)
    side = None
    for pattern in (_SIDE_PREFIX, _SIDE_SUFFIX, _SIDE_WORD, _SIDE_CAMEL):
        m = pattern.search(n)
        if m:
            side = next(g for g in m.groups() if g)[0].lower()
            n = (n[:m.start()] + n[m.end():]).strip(" _.-")
            break
    n, later = _index(n)
    word = _SEP.sub("", n).lower()
    return Parsed(side, word, index or later, prefix)


def plain(name: str) -> str:
    """A name without its namespace, known prefix, separators and letter case (its side
    and index kept): ``"mixamorig:LeftHandIndex1"`` -> ``"lefthandindex1"``."""
    n = re.split(r"[:|]", name)[-1]
    low = n.lower()
    for p in _PREFIXES:
        if low.startswith(p) and len(n) > len(p):
            n = n[len(p):]
            break
    return _SEP.sub("", n).lower()


def _role(convention: Convention, p: Parsed) -> str | None:
    for role, words in convention.words.items():
        if p.word in words and (p.side is not None) == (role in SIDED):
            return role
    return None


def role_of(name: str, convention: Convention) -> str | None:
    """The role (one of :data:`ROLES`) a bone's name gives in ``convention``; a word it
    does not know, by the other conventions where two or more know it and all agree; None
    for a name that is no role (a finger, a twist helper, an IK target, ``HeadTop_End``),
    and for Rigify's ``MCH-`` mechanism bones."""
    p = parse(name)
    if p.prefix == "mch":
        return None
    own = _role(convention, p)
    if own is not None or p.word in convention.others or any(
            p.word in w for w in convention.words.values()):
        return own
    others = [r for r in (_role(c, p) for c in CONVENTIONS if c is not convention) if r]
    return others[0] if len(others) >= 2 and len(set(others)) == 1 else None


def head_part(name: str) -> bool:
    """Whether a bone's name says it is a part of the head (``face``, ``jaw``, ``eye.L``,
    ``lEar``, ``CC_Base_JawRoot``, ``upperTeeth``), not the head."""
    word = parse(name).word
    return any(word.startswith(w) or word.endswith(w) for w in HEAD_PARTS)


def detect(names: Sequence[str]) -> Convention:
    """The convention that reads the most of ``names`` as roles (ties: the one whose
    prefixes they carry, then the table's order)."""
    parsed = [parse(n) for n in names]

    def score(c: Convention) -> tuple[int, int]:
        return (sum(_role(c, p) is not None for p in parsed),
                sum(p.prefix in c.marks for p in parsed))

    return max(CONVENTIONS, key=score)  # max keeps the first of equals
