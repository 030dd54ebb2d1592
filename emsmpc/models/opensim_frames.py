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

Left-leg data: our model is a right leg. OpenSim's left leg is its mirror image in the
sagittal plane (ground Z -> -Z); :func:`mirror_rotation` maps a left-leg orientation to
the right leg's (``S R S``, S = diag(1, 1, -1), a proper rotation again).
"""

from __future__ import annotations

import numpy as np

from emsmpc.errors import ConfigError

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
    "SAGITTAL_MIRROR",
    "SEGMENTS",
    "SIDES",
    "check_side",
    "imu_label",
    "mirror_rotation",
    "opensim_body",
    "pelvis_rotation",
    "segment_of_label",
]
