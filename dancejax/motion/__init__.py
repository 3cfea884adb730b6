"""Motion itself: quaternions (quat, npquat), the BVH file and its Motion (bvh), the
skeleton and forward kinematics (skeleton), the ground under the dancer and IK (ground),
kinematic beats (beats), a dance onto another rig (retarget). Imports only ``core``.
"""
