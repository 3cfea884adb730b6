"""Bone names (dancejax.motion.bone_names): each convention's real bone names, name by name, read
in the convention their rig's names as a whole are detected to follow."""

from __future__ import annotations

import pytest

from dancejax.motion import bone_names

# Per convention, real rigs' names -> the role and side each must be read as (None: no
# role: fingers, twist helpers, IK targets, end markers, face bones). Each list is one
# rig's names (a few of its right side's too), so that detect() sees them as a whole.
S = "spine"
REAL = {
    "mixamo": {f"mixamorig:{n}": r for n, r in {
        "Hips": "hips", "Spine": S, "Spine1": S, "Spine2": S, "Neck": "neck", "Head": "head",
        "HeadTop_End": None, "LeftEye": None, "LeftShoulder": "clavicle.l",
        "LeftArm": "upper_arm.l", "LeftForeArm": "forearm.l", "LeftHand": "hand.l",
        "LeftHandIndex1": None, "LeftHandThumb2": None, "LeftUpLeg": "thigh.l",
        "LeftLeg": "shin.l", "LeftFoot": "foot.l", "LeftToeBase": "toe.l",
        "LeftToe_End": None, "RightShoulder": "clavicle.r", "RightArm": "upper_arm.r",
        "RightLeg": "shin.r"}.items()},
    "mixamo/cmu-asf": {  # CMU's ASF conversions (cgspeed's BVH) use Mixamo's words
        "Hips": "hips", "LHipJoint": None, "LeftUpLeg": "thigh.l", "LeftLeg": "shin.l",
        "LeftFoot": "foot.l", "LeftToeBase": "toe.l", "LowerBack": S, "Spine": S,
        "Spine1": S, "Neck": "neck", "Neck1": "neck", "Head": "head",
        "LeftShoulder": "clavicle.l", "LeftArm": "upper_arm.l", "LeftForeArm": "forearm.l",
        "LeftHand": "hand.l", "LeftFingerBase": None, "LThumb": None,
        "RightUpLeg": "thigh.r"},
    "blender": {  # Rigify's generated rig: its deform, original and mechanism layers
        "root": None, "DEF-spine": S, "DEF-spine.001": S, "DEF-spine.003": S,
        "DEF-spine.004": S, "DEF-spine.006": S, "DEF-pelvis.L": None, "DEF-breast.L": None,
        "DEF-shoulder.L": "clavicle.l", "DEF-upper_arm.L": "upper_arm.l",
        "DEF-upper_arm.L.001": "upper_arm.l", "DEF-forearm.L": "forearm.l",
        "DEF-forearm.L.001": "forearm.l", "DEF-hand.L": "hand.l", "DEF-f_index.01.L": None,
        "DEF-thigh.L": "thigh.l", "DEF-thigh.L.001": "thigh.l", "DEF-shin.L": "shin.l",
        "DEF-shin.L.001": "shin.l", "DEF-foot.L": "foot.l", "DEF-toe.L": "toe.l",
        "ORG-upper_arm.L": "upper_arm.l", "MCH-upper_arm_ik.L": None,
        "MCH-forearm_tweak.L": None, "DEF-upper_arm.R": "upper_arm.r",
        "DEF-shin.R.001": "shin.r", "face": None, "DEF-jaw": None},
    "blender/metarig": {  # Blender's plain human metarig and hand-made rigs like it
        "hips": "hips", "pelvis": "hips", "spine": S, "spine.001": S, "chest": S,
        "neck": "neck", "head": "head", "face": None, "eye.L": None,
        "shoulder.L": "clavicle.l", "upper_arm.L": "upper_arm.l", "forearm.L": "forearm.l",
        "hand.L": "hand.l", "thigh.L": "thigh.l", "shin.L": "shin.l", "foot.L": "foot.l",
        "toe.L": "toe.l", "heel.02.L": None, "shoulder_r": "clavicle.r",
        "upper_arm_r": "upper_arm.r"},
    "unreal": {
        "root": None, "pelvis": "hips", "spine_01": S, "spine_02": S, "spine_03": S,
        "spine_05": S, "neck_01": "neck", "neck_02": "neck", "head": "head",
        "clavicle_l": "clavicle.l", "upperarm_l": "upper_arm.l", "lowerarm_l": "forearm.l",
        "hand_l": "hand.l", "index_01_l": None, "upperarm_twist_01_l": None,
        "lowerarm_twist_01_l": None, "thigh_l": "thigh.l", "calf_l": "shin.l",
        "foot_l": "foot.l", "ball_l": "toe.l", "thigh_twist_01_l": None,
        "calf_twist_01_l": None, "ik_foot_root": None, "ik_foot_l": None,
        "ik_hand_gun": None, "clavicle_r": "clavicle.r", "calf_r": "shin.r"},
    "cmu": {  # the corpus's BVH (Poser's names)
        "hip": "hips", "abdomen": S, "chest": S, "neck": "neck", "head": "head",
        "leftEye": None, "lCollar": "clavicle.l", "lShldr": "upper_arm.l",
        "lForeArm": "forearm.l", "lHand": "hand.l", "lThumb1": None, "lIndex2": None,
        "lButtock": None, "lThigh": "thigh.l", "lShin": "shin.l", "lFoot": "foot.l",
        "rCollar": "clavicle.r", "rShldr": "upper_arm.r", "rShin": "shin.r"},
    "smpl": {
        "pelvis": "hips", "left_hip": "thigh.l", "right_hip": "thigh.r", "spine1": S,
        "left_knee": "shin.l", "spine2": S, "left_ankle": "foot.l", "spine3": S,
        "left_foot": "toe.l", "neck": "neck", "left_collar": "clavicle.l", "head": "head",
        "left_shoulder": "upper_arm.l", "left_elbow": "forearm.l", "left_wrist": "hand.l",
        "left_hand": None, "right_shoulder": "upper_arm.r", "right_foot": "toe.r",
        "jaw": None, "left_eye_smplhf": None, "left_index1": None},
    "smpl/fbx": {
        "m_avg_Pelvis": "hips", "m_avg_L_Hip": "thigh.l", "m_avg_L_Knee": "shin.l",
        "m_avg_L_Ankle": "foot.l", "m_avg_L_Foot": "toe.l", "m_avg_Spine1": S,
        "m_avg_Spine3": S, "m_avg_Neck": "neck", "m_avg_Head": "head",
        "m_avg_L_Collar": "clavicle.l", "m_avg_L_Shoulder": "upper_arm.l",
        "m_avg_L_Elbow": "forearm.l", "m_avg_L_Wrist": "hand.l", "m_avg_L_Hand": None,
        "m_avg_R_Shoulder": "upper_arm.r"},
    "biped": {
        "Bip01": None, "Bip01 Pelvis": "hips", "Bip01 Spine": S, "Bip01 Spine1": S,
        "Bip01 Spine2": S, "Bip01 Neck": "neck", "Bip01 Head": "head", "Bip01 HeadNub": None,
        "Bip01 L Clavicle": "clavicle.l", "Bip01 L UpperArm": "upper_arm.l",
        "Bip01 L Forearm": "forearm.l", "Bip01 L Hand": "hand.l", "Bip01 L Finger0": None,
        "Bip01 L ForeTwist": None, "Bip01 L Thigh": "thigh.l", "Bip01 L Calf": "shin.l",
        "Bip01 L Foot": "foot.l", "Bip01 L Toe0": "toe.l", "Bip01 L Toe0Nub": None,
        "Bip001 R Calf": "shin.r", "Bip001 R UpperArm": "upper_arm.r"},
    "vrm": {  # the VRM humanoid's own bone names
        "hips": "hips", "spine": S, "chest": S, "upperChest": S, "neck": "neck",
        "head": "head", "leftEye": None, "jaw": None, "leftShoulder": "clavicle.l",
        "leftUpperArm": "upper_arm.l", "leftLowerArm": "forearm.l", "leftHand": "hand.l",
        "leftThumbProximal": None, "leftUpperLeg": "thigh.l", "leftLowerLeg": "shin.l",
        "leftFoot": "foot.l", "leftToes": "toe.l", "rightShoulder": "clavicle.r",
        "rightLowerLeg": "shin.r"},
    "vrm/vroid": {
        "J_Bip_C_Hips": "hips", "J_Bip_C_Spine": S, "J_Bip_C_Chest": S,
        "J_Bip_C_UpperChest": S, "J_Bip_C_Neck": "neck", "J_Bip_C_Head": "head",
        "J_Adj_L_FaceEye": None, "J_Bip_L_Shoulder": "clavicle.l",
        "J_Bip_L_UpperArm": "upper_arm.l", "J_Bip_L_LowerArm": "forearm.l",
        "J_Bip_L_Hand": "hand.l", "J_Bip_L_Index1": None, "J_Bip_L_UpperLeg": "thigh.l",
        "J_Bip_L_LowerLeg": "shin.l", "J_Bip_L_Foot": "foot.l", "J_Bip_L_ToeBase": "toe.l",
        "J_Sec_Hair1_01": None, "J_Bip_R_UpperArm": "upper_arm.r"},
    "daz": {  # Genesis 8
        "hip": "hips", "pelvis": None, "abdomenLower": S, "abdomenUpper": S,
        "chestLower": S, "chestUpper": S, "neckLower": "neck", "neckUpper": "neck",
        "head": "head", "lowerJaw": None, "lEye": None, "upperTeeth": None,
        "lPectoral": None, "lCollar": "clavicle.l", "lShldrBend": "upper_arm.l",
        "lShldrTwist": "upper_arm.l", "lForearmBend": "forearm.l",
        "lForearmTwist": "forearm.l", "lHand": "hand.l", "lCarpal1": None, "lThumb1": None,
        "lThighBend": "thigh.l", "lThighTwist": "thigh.l", "lShin": "shin.l",
        "lFoot": "foot.l", "lMetatarsals": None, "lToe": "toe.l", "lBigToe": None,
        "rShldrBend": "upper_arm.r", "rShin": "shin.r"},
    "cc": {  # Character Creator 3 / 4
        "CC_Base_BoneRoot": None, "CC_Base_Hip": "hips", "CC_Base_Pelvis": None,
        "CC_Base_Waist": S, "CC_Base_Spine01": S, "CC_Base_Spine02": S,
        "CC_Base_NeckTwist01": "neck", "CC_Base_NeckTwist02": "neck", "CC_Base_Head": "head",
        "CC_Base_JawRoot": None, "CC_Base_L_Eye": None, "CC_Base_FacialBone": None,
        "CC_Base_L_Clavicle": "clavicle.l", "CC_Base_L_Upperarm": "upper_arm.l",
        "CC_Base_L_UpperarmTwist01": None, "CC_Base_L_Forearm": "forearm.l",
        "CC_Base_L_ForearmTwist01": None, "CC_Base_L_ElbowShareBone": None,
        "CC_Base_L_Hand": "hand.l", "CC_Base_L_Index1": None, "CC_Base_L_Thigh": "thigh.l",
        "CC_Base_L_ThighTwist01": None, "CC_Base_L_Calf": "shin.l",
        "CC_Base_L_CalfTwist01": None, "CC_Base_L_Foot": "foot.l",
        "CC_Base_L_ToeBase": "toe.l", "CC_Base_L_BigToe1": None, "CC_Base_L_RibsTwist": None,
        "CC_Base_R_Calf": "shin.r"},
    "makehuman": {  # MakeHuman's default skeleton
        "root": "hips", "spine05": S, "spine04": S, "spine03": S, "spine02": S,
        "spine01": S, "neck01": "neck", "neck02": "neck", "neck03": "neck", "head": "head",
        "jaw": None, "eye.L": None, "breast.L": None, "clavicle.L": "clavicle.l",
        "shoulder01.L": None, "upperarm01.L": "upper_arm.l", "upperarm02.L": "upper_arm.l",
        "lowerarm01.L": "forearm.l", "lowerarm02.L": "forearm.l", "wrist.L": "hand.l",
        "metacarpal1.L": None, "finger1-1.L": None, "pelvis.L": None,
        "upperleg01.L": "thigh.l", "upperleg02.L": "thigh.l", "lowerleg01.L": "shin.l",
        "lowerleg02.L": "shin.l", "foot.L": "foot.l", "toe1-1.L": "toe.l",
        "toe5-3.L": "toe.l", "upperarm01.R": "upper_arm.r"},
}
CASES = [(rig, name, want) for rig, names in REAL.items() for name, want in names.items()]


def test_the_table_has_every_convention_and_role():
    assert {rig.split("/")[0] for rig in REAL} == {c.name for c in bone_names.CONVENTIONS}
    for c in bone_names.CONVENTIONS:
        assert set(c.words) == set(bone_names.ROLES) and all(c.words.values()), c.name


@pytest.mark.parametrize("rig", sorted(REAL))
def test_a_rigs_names_as_a_whole_say_its_convention(rig):
    assert bone_names.detect(list(REAL[rig])).name == rig.split("/")[0]


@pytest.mark.parametrize("rig, name, want", CASES, ids=[f"{r}:{n}" for r, n, _ in CASES])
def test_every_name_of_every_convention(rig, name, want):
    convention = bone_names.detect(list(REAL[rig]))
    role = bone_names.role_of(name, convention)
    got = None if role is None else (
        role if role in bone_names.CENTRE else f"{role}.{bone_names.parse(name).side}")
    assert got == want, (name, convention.name)


def test_one_word_many_bones():
    """``shoulder`` is the clavicle to Blender, Mixamo and VRM, the upper arm to SMPL, no
    role to MakeHuman (a helper between its clavicle and upper arm); ``hip`` is the hips
    to CMU and the thigh to SMPL; ``foot`` is the toes to SMPL."""
    by = {c.name: c for c in bone_names.CONVENTIONS}
    assert bone_names.role_of("shoulder.L", by["blender"]) == "clavicle"
    assert bone_names.role_of("mixamorig:LeftShoulder", by["mixamo"]) == "clavicle"
    assert bone_names.role_of("leftShoulder", by["vrm"]) == "clavicle"
    assert bone_names.role_of("left_shoulder", by["smpl"]) == "upper_arm"
    assert bone_names.role_of("shoulder01.L", by["makehuman"]) is None
    assert bone_names.role_of("upper_arm.L", by["blender"]) == "upper_arm"
    assert bone_names.role_of("hip", by["cmu"]) == "hips"
    assert bone_names.role_of("L_Hip", by["smpl"]) == "thigh"
    assert bone_names.role_of("left_foot", by["smpl"]) == "toe"
    assert bone_names.role_of("mixamorig:LeftLeg", by["mixamo"]) == "shin"


def test_a_word_its_convention_does_not_know_is_read_where_the_others_agree():
    by = {c.name: c for c in bone_names.CONVENTIONS}
    assert bone_names.role_of("calf_l", by["blender"]) == "shin"  # Unreal, Biped, CC
    assert bone_names.role_of("lowerarm.L", by["blender"]) == "forearm"  # Unreal, VRM, MH
    assert bone_names.role_of("LeftShoulder", by["unreal"]) is None  # clavicle or upper arm
    assert bone_names.role_of("root", by["unreal"]) is None  # MakeHuman's hips alone


@pytest.mark.parametrize("name, want", [
    ("mixamorig:LeftForeArm", ("l", "forearm", 0, "mixamorig")),
    ("mixamorig_RightHand", ("r", "hand", 0, "mixamorig")),
    ("DEF-upper_arm.L.001", ("l", "upperarm", 1, "def")),
    ("Bip01 L Toe0", ("l", "toe", 0, "bip01")),
    ("spine_03", (None, "spine", 3, "")),
    ("upperarm_twist_01_l", ("l", "upperarmtwist", 1, "")),
    ("toe1-1.L", ("l", "toe", 1, "")),
    ("lShldrBend", ("l", "shldrbend", 0, "")),
    ("LHipJoint", ("l", "hipjoint", 0, "")),
    ("m_avg_L_Wrist", ("l", "wrist", 0, "m_avg")),
    ("J_Bip_C_UpperChest", (None, "upperchest", 0, "j_bip_c")),
    ("HandRight", ("r", "hand", 0, "")),
    ("lowerJaw", (None, "lowerjaw", 0, "")),  # a lower-case l before a small letter: no side
    ("Root", (None, "root", 0, "")),
    ("LowerBack", (None, "lowerback", 0, "")),
])
def test_parse(name, want):
    assert tuple(bone_names.parse(name)) == want


def test_head_parts():
    for name in ("face", "DEF-jaw", "eye.L", "lEar", "CC_Base_JawRoot", "upperTeeth",
                 "J_Adj_L_FaceEye", "CC_Base_FacialBone", "brow.T.L"):
        assert bone_names.head_part(name), name
    for name in ("head", "neck", "forearm.L", "HeadTop_End", "spine.006", "lShin"):
        assert not bone_names.head_part(name), name
