"""Synthetic RGBD data: the articulated SDF hand model (thesis §4.3) and a clean renderer.

Public API (numpy only): :class:`HandShape`, :func:`forward_kinematics`, :func:`hand_sdf`,
:func:`sdf_normals`, the scene records :class:`HandInstance`, :class:`Plane`,
:class:`Sphere`, :class:`Ellipsoid`, :class:`Box`, :class:`Capsule`, :class:`RoundedCone`,
:class:`Light`, :class:`Scene`, and :func:`render` -> :class:`RenderResult`.
"""

from glovelabel.synth.hand import (
    FINGER_JOINTS,
    FINGER_NAMES,
    JOINT_LIMITS_DEG,
    JOINT_NAMES,
    N_DOF,
    N_JOINTS,
    PALM_JOINTS,
    PARENTS,
    HandGeometry,
    HandShape,
    clip_theta,
    forward_kinematics,
    global_rotation,
    hand_geometry,
    hand_sdf,
    hand_sdf_geometry,
    rest_pose,
    sdf_normals,
    sdf_penalty,
    smin,
    theta_from,
    theta_to_degrees,
)
from glovelabel.synth.primitives import (
    GLOVE,
    MATTE,
    PLASTIC,
    SKIN,
    Box,
    Capsule,
    Ellipsoid,
    Material,
    Plane,
    RoundedCone,
    Sphere,
    euler_rotation,
)
from glovelabel.synth.render import HandInstance, Light, RenderResult, Scene, render

__all__ = [
    "FINGER_JOINTS", "FINGER_NAMES", "JOINT_LIMITS_DEG", "JOINT_NAMES", "N_DOF", "N_JOINTS", "PALM_JOINTS",
    "PARENTS", "HandGeometry", "HandShape", "clip_theta", "forward_kinematics", "global_rotation",
    "hand_geometry", "hand_sdf", "hand_sdf_geometry", "rest_pose", "sdf_normals", "sdf_penalty", "smin", "theta_from",
    "theta_to_degrees", "GLOVE", "MATTE", "PLASTIC", "SKIN", "Box", "Capsule", "Ellipsoid", "Material",
    "Plane", "RoundedCone", "Sphere", "euler_rotation", "HandInstance", "Light", "RenderResult", "Scene",
    "render",
]
