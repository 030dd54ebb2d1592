"""Where our frames sit in OpenSim's: ground and pelvis axes, body and IMU names.

OpenSim's ground (and the pelvis of its gait models in their default pose): X anterior,
Y up, Z to the right. Our pelvis frame {0} (``chain.leg5_chain``): x0 up the trunk, y0 to
the right, z0 anterior. So, for an upright pelvis facing +X,

    our x0 -> OpenSim +Y,   our y0 -> OpenSim +Z,   our z0 -> OpenSim +X,

a cyclic permutation of the axes (a proper rotation, det +1):
:data:`PELVIS_AXES_IN_OPENSIM` has our axes as its columns, so a vector v0 in {0} is
``PELVIS_AXES_IN_OPENSIM @ v0`` in OpenSim's pelvis frame.

Segments and the OpenSim bodies that carry them (OpenSense names its IMU columns
``<body>_imu``):

=========  =================  ==============================
segment    OpenSim body       our frame (``LowerLimb`` index)
=========  =================  ==============================
pelvis     ``pelvis``         {0} (the base)
thigh      ``femur_<side>``   {3} ("thigh")
shank      ``tibia_<side>``   {4} ("shank")
foot       ``calcn_<side>``   {5} ("foot")
=========  =================  ==============================

The pelvis's orientation in ground is given by OpenSim's three pelvis coordinates
(gait2392, Rajagopal2015): ``pelvis_tilt`` about Z, then ``pelvis_list`` about the new
X, then ``pelvis_rotation`` about the new Y (body-fixed Z-X-Y):
``R_ground_pelvis = Rz(tilt) Rx(list) Ry(rotation)``.

OpenSim's body frames: in gait2392 and Rajagopal2015 every body's frame is aligned with
the pelvis's (X anterior, Y up, Z right) when all coordinates are 0, i.e. standing, our
q = 0. In our export each sits at the segment's proximal joint centre (femur: the hip
centre; tibia: the knee; calcn: the ankle); OpenSim's own models put the femur's origin
at the hip centre too, the tibia's near the knee (9 mm from it in Rajagopal2015) and
the calcaneus's at the subtalar joint, which changes positions, not orientations.
:func:`opensim_body_in_link` gives that frame in our link frame, a constant per
segment: our femur frame {3} times it is OpenSim's femur frame, at every pose.

Left-leg data: our model is a right leg. OpenSim's left leg is its mirror image in the
sagittal plane (ground Z -> -Z); :func:`mirror_rotation` maps a left-leg orientation to
the right leg's (``S R S``, S = diag(1, 1, -1), a proper rotation again).
"""

from __future__ import annotations

import numpy as np

from emsmpc.errors import ConfigError
from emsmpc.models.chain import KinematicChain
from emsmpc.models.kinematics import fixed_transform

#: Columns: our x0, y0, z0 in OpenSim's pelvis (= ground, upright pelvis) axes.
PELVIS_AXES_IN_OPENSIM = np.array([
    [0.0, 0.0, 1.0],
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
])
#: The reflection of the sagittal plane in OpenSim's ground (Z is lateral).
SAGITTAL_MIRROR = np.diag([1.0, 1.0, -1.0])

#: segment -> (OpenSim body stem, our frame index in ``LowerLimb.forward_kinematics``'s
#: numbering: 0 the base {0}, 3 the thigh {3}, ...).
SEGMENTS: dict[str, tuple[str, int]] = {
    "pelvis": ("pelvis", 0),
    "thigh": ("femur", 3),
    "shank": ("tibia", 4),
    "foot": ("calcn", 5),
}
#: The pelvis coordinates of OpenSim's gait models, in the order they rotate.
PELVIS_COORDINATES: tuple[str, ...] = ("pelvis_tilt", "pelvis_list", "pelvis_rotation")
SIDES: tuple[str, ...] = ("r", "l")


def check_side(side: str) -> str:
    """``side`` itself if it is "r" or "l", else ConfigError naming the allowed values."""
    if side not in SIDES:
        raise ConfigError(f"side must be one of {list(SIDES)}, got {side!r}")
    return side


def opensim_body(segment: str, side: str = "r") -> str:
    """The OpenSim body that carries ``segment`` ("pelvis", "femur_r", "tibia_l", ...)."""
    if segment not in SEGMENTS:
        raise ConfigError(f"segment must be one of {list(SEGMENTS)}, got {segment!r}")
    stem = SEGMENTS[segment][0]
    return stem if segment == "pelvis" else f"{stem}_{check_side(side)}"


def imu_label(segment: str, side: str = "r") -> str:
    """OpenSense's column label of the IMU on ``segment`` ("femur_r_imu", ...)."""
    return f"{opensim_body(segment, side)}_imu"


def segment_of_label(label: str, side: str = "r") -> str | None:
    """The segment whose IMU column is ``label`` on ``side``, or None."""
    for seg in SEGMENTS:
        if imu_label(seg, side) == label:
            return seg
    return None


#: The proximal joint of each segment's OpenSim body: the index of the chain frame
#: whose origin is the body's origin ({1}: the hip centre, {4}: the knee, {5}: the ankle).
PROXIMAL_FRAME: dict[str, int] = {"thigh": 1, "shank": 4, "foot": 5}


def opensim_body_in_link(chain: KinematicChain, segment: str) -> np.ndarray:
    """(4, 4) OpenSim's body frame of ``segment`` in our link frame of it (constant).

    The body frame: origin at the segment's proximal joint centre
    (:data:`PROXIMAL_FRAME`), axes OpenSim's ground axes (X anterior, Y up, Z right)
    at q = 0. For the pelvis: origin at the pelvis centre, {0}'s origin, axes
    ``PELVIS_AXES_IN_OPENSIM.T`` in {0}. Then ``T_0_link(q) @ opensim_body_in_link``
    is the body in {0} at every q (both are fixed in the segment)."""
    if segment not in SEGMENTS:
        raise ConfigError(f"segment must be one of {list(SEGMENTS)}, got {segment!r}")
    T_body = np.eye(4)
    T_body[:3, :3] = PELVIS_AXES_IN_OPENSIM.T  # OpenSim's axes in {0}
    if segment == "pelvis":
        return T_body
    poses, T = [], chain.base_matrix.copy()
    for row in chain.joints:
        T = T @ fixed_transform(row)
        poses.append(T)
    T_body[:3, 3] = poses[PROXIMAL_FRAME[segment] - 1][:3, 3]
    return np.linalg.inv(poses[SEGMENTS[segment][1] - 1]) @ T_body


def pelvis_rotation(tilt: float, list_: float, rotation: float) -> np.ndarray:
    """(3, 3) R_ground_pelvis = Rz(tilt) Rx(list) Ry(rotation), angles in rad."""
    ct, st = np.cos(tilt), np.sin(tilt)
    cl, sl = np.cos(list_), np.sin(list_)
    cr, sr = np.cos(rotation), np.sin(rotation)
    Rz = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cl, -sl], [0.0, sl, cl]])
    Ry = np.array([[cr, 0.0, sr], [0.0, 1.0, 0.0], [-sr, 0.0, cr]])
    return Rz @ Rx @ Ry


def mirror_rotation(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) the sagittal mirror image S R S of rotation(s) R in OpenSim's ground."""
    S = SAGITTAL_MIRROR
    return S @ np.asarray(R, dtype=float) @ S


__all__ = [
    "PELVIS_AXES_IN_OPENSIM",
    "PELVIS_COORDINATES",
    "PROXIMAL_FRAME",
    "SAGITTAL_MIRROR",
    "SEGMENTS",
    "SIDES",
    "check_side",
    "imu_label",
    "mirror_rotation",
    "opensim_body",
    "opensim_body_in_link",
    "pelvis_rotation",
    "segment_of_label",
]
