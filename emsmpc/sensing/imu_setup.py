"""How IMU orientation data relate to the model: OpenSense's conventions and calibration.

An IMU reports its sensor frame S in its own world frame (Z up for most vendors, heading
from the magnetometer). OpenSense (OpenSim's IMU tools) brings every orientation into
OpenSim's ground (X anterior, Y up, Z right) in two steps, and places each sensor on
its body from a static trial; we do the same, with OpenSim's definitions:

1. ``sensor_to_opensim``: space-fixed X-Y-Z Euler angles (rad) of a fixed rotation of
   the data's world, ``R = Rz(c) Ry(b) Rx(a)`` (OpenSim's ``sensor_to_opensim_rotations``;
   (-pi/2, 0, 0) turns Z-up data Y-up).
2. Heading correction: a rotation about ground Y so that one axis (``base_heading_axis``,
   "x", "-x", ... "-z") of a base IMU (``base_imu``, the pelvis's) points along +X, the
   model's forward direction, in the calibration trial (OpenSim's IMUPlacer). We take the
   heading of that axis's horizontal projection; OpenSim takes the angle of the axis
   itself, which is the same for a horizontal axis and differs only by a rotation the
   free pelvis absorbs (joint angles are unaffected either way).
3. Calibration: with the leg in a known pose, each sensor's fixed rotation to its
   segment is ``R_segment_sensor = R_ground_segment(pose)^T R_ground_sensor`` (the
   IMUPlacer's ``R_FB``), from the mean orientation of the static trial (OpenSim uses its
   first row; the mean over the trial is less noisy). The poses by name
   (:data:`CALIBRATION_POSES`): seated (hip flexion 90, knee 90, ankle 0 deg) and
   standing (q = 0), the pelvis upright facing +X; supine (q = 0), the pelvis on its
   back with the feet toward +X (then the heading axis is the base IMU's axis that
   points toward the feet). By default the pose is told from the trial where that can
   be done (:func:`detect_posture`: gravity in the base IMU tells an upright pelvis from
   a lying one, not seated from standing).

Left-leg data are mirrored onto our right-leg model in ground (``opensim_frames``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from emsmpc.errors import ConfigError
from emsmpc.models.chain import KinematicChain
from emsmpc.models.kinematics import point_jacobian
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.opensim_frames import (
    PELVIS_AXES_IN_OPENSIM,
    SEGMENTS,
    check_side,
    imu_label,
    mirror_rotation,
    segment_of_label,
)
from emsmpc.models.posture import Posture

#: OpenSense's example value: Z-up sensor data to OpenSim's Y-up ground (rad).
DEFAULT_SENSOR_TO_OPENSIM: tuple[float, float, float] = (-math.pi / 2, 0.0, 0.0)
HEADING_AXES: tuple[str, ...] = ("x", "-x", "y", "-y", "z", "-z")
#: Default base IMU and its forward axis (OpenSense's examples: pelvis_imu, z).
DEFAULT_BASE_IMU = "pelvis_imu"
DEFAULT_HEADING_AXIS = "z"
#: Largest |norm - 1| of a quaternion taken as a unit quaternion (then normalised).
QUATERNION_NORM_TOLERANCE = 1e-2
#: Seated calibration pose (hip flexion, abduction, rotation, knee, ankle), deg.
SEATED_POSE_DEG: tuple[float, ...] = Posture.SEATED.default_q_deg
#: Our pelvis frame {0} lying on its back in ground, columns x0, y0, z0: the trunk along
#: -X (the feet toward +X, the model's forward), anterior up (+Y), right along +Z. OpenSim's
#: pelvis coordinates of it: tilt +90 deg, list 0, rotation 0 (inside the IK's bounds).
SUPINE_AXES_IN_OPENSIM = np.array([
    [-1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.0, 1.0, 0.0],
])
#: deg: a base IMU heading axis within this of vertical says the pelvis is lying.
LYING_AXIS_DEG = 45.0


@dataclass(frozen=True, eq=False)
class CalibrationPose:
    """A named calibration pose: the leg's pose and the pelvis's attitude in ground.

    Attributes:
        name: "seated", "standing" or "supine".
        q_deg: (5,) deg, the leg's pose in q order.
        ground_0: (3, 3) our pelvis frame {0}'s axes (columns) in OpenSim's ground.
        heading: what the base IMU's heading axis points along (ground +X) in this pose.
    """

    name: str
    q_deg: tuple[float, ...]
    ground_0: np.ndarray
    heading: str

    @property
    def q(self) -> np.ndarray:
        """(5,) rad."""
        return np.radians(self.q_deg)


#: The calibration poses by name. Seated: on a therapy table, hip and knee at 90 deg;
#: standing: the leg straight (q = 0); supine: lying on the back, the leg straight.
CALIBRATION_POSES: dict[str, CalibrationPose] = {
    "seated": CalibrationPose("seated", Posture.SEATED.default_q_deg, PELVIS_AXES_IN_OPENSIM,
                              "forward (anterior)"),
    "standing": CalibrationPose("standing", Posture.STANDING.default_q_deg,
                                PELVIS_AXES_IN_OPENSIM, "forward (anterior)"),
    "supine": CalibrationPose("supine", Posture.SUPINE.default_q_deg, SUPINE_AXES_IN_OPENSIM,
                              "toward the feet"),
}
#: ``posture`` values :func:`calibrate` takes: a pose name, or "auto" (from the trial).
POSTURE_CHOICES: tuple[str, ...] = ("auto", *CALIBRATION_POSES)


def sensor_to_opensim_matrix(angles: Sequence[float]) -> np.ndarray:
    """(3, 3) the rotation of space-fixed X-Y-Z Euler angles (rad), Rz Ry Rx."""
    a = np.asarray(angles, dtype=float).ravel()
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ConfigError(f"sensor_to_opensim must be 3 finite angles in rad, got {angles!r}")
    return Rotation.from_euler("xyz", a).as_matrix()  # lowercase: extrinsic (space-fixed)


def heading_rotation(R_base: np.ndarray, axis: str) -> tuple[np.ndarray, float]:
    """(3, 3) rotation about ground Y that points ``axis`` of the base IMU (orientation
    R_base in ground) along +X, and its angle (rad)."""
    if axis not in HEADING_AXES:
        raise ConfigError(f"base_heading_axis must be one of {list(HEADING_AXES)}, got {axis!r}")
    v = np.asarray(R_base, dtype=float)[:, "xyz".index(axis[-1])] * (-1 if axis[0] == "-" else 1)
    if math.hypot(v[0], v[2]) < 0.1:
        raise ConfigError(
            f"the base IMU's {axis} axis is within {math.degrees(math.asin(0.1)):.0f} deg of "
            "vertical in the calibration trial: it has no heading; choose its forward axis"
        )
    psi = math.atan2(v[2], v[0])
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]), psi


def segment_rotations(limb: LowerLimb, segments: Sequence[str], q: np.ndarray,
                      ground_0: np.ndarray = PELVIS_AXES_IN_OPENSIM) -> np.ndarray:
    """(m, 3, 3) orientations in OpenSim's ground of the segments' frames at the full
    pose q (5,) rad (our frames: pelvis = {0}), the pelvis frame {0} at ``ground_0``
    (default upright, facing +X)."""
    poses = limb.forward_kinematics(np.asarray(q, dtype=float))
    return np.array(segment_frames(np.asarray(ground_0, dtype=float), poses, segments))


def detect_posture(R_base_ground: np.ndarray | None, axis: str | None) -> tuple[str, str]:
    """The calibration pose a static trial shows, and why: (name, reason).

    Only the pelvis's attitude can be told, from gravity in the base IMU: its heading
    axis (OpenSense's: forward when upright) horizontal means an upright pelvis, up means
    lying on the back. Seated and standing look alike to it; an upright pelvis is taken
    as seated (the reference problems' posture) and the reason says so. ConfigError for
    a lying pelvis: its heading (where the feet point) cannot be told from the axis that
    points up, and for a prone one (not a pose here).

    Args:
        R_base_ground: (3, 3) the base IMU's mean orientation in the Y-up world, or None
            without a base IMU (then seated is assumed).
        axis: the base IMU's heading axis ("x", "-x", ... "-z"), or None.
    """
    if R_base_ground is None or axis is None:
        return "seated", "assumed (no base IMU heading axis to tell the pelvis's attitude)"
    v = np.asarray(R_base_ground, dtype=float)[:, "xyz".index(axis[-1])]
    v = v * (-1 if axis[0] == "-" else 1)
    tilt = math.degrees(math.acos(float(np.clip(abs(v[1]) / np.linalg.norm(v), -1, 1))))
    if tilt < LYING_AXIS_DEG:
        if v[1] < 0:
            raise ConfigError(
                f"the calibration trial looks prone: the base IMU's {axis} axis (forward "
                f"when upright) points down ({tilt:.0f} deg from vertical); calibrate "
                "seated, standing or supine")
        raise ConfigError(
            f"the calibration trial looks supine: the base IMU's {axis} axis (forward when "
            f"upright) points up ({tilt:.0f} deg from vertical). Give the pose (--pose "
            "supine) and the base IMU's axis that points toward the feet (--heading-axis)")
    return "seated", (
        f"assumed: the pelvis is upright (the base IMU's {axis} axis {90 - tilt:.0f} deg "
        "from horizontal), and a static trial cannot tell seated from standing; give the "
        "pose (--pose standing) if the subject stood")


def segment_frames(R_ground_0: Any, poses: Sequence[Any], segments: Sequence[str]) -> list[Any]:
    """Each segment's rotation in ground from the pelvis frame's R_ground_0 and the
    chain's poses T1..T6 in {0} (numbers or CasADi expressions alike)."""
    out = []
    for seg in segments:
        k = SEGMENTS[seg][1]
        out.append(R_ground_0 if k == 0 else R_ground_0 @ poses[k - 1][:3, :3])
    return out


def segment_angular_jacobians(chain: KinematicChain, poses: Sequence[Any],
                              segments: Sequence[str]) -> list[Any | None]:
    """(3, n) angular rows, in {0}, of each segment frame's geometric Jacobian (None for
    the pelvis, which the chain does not move)."""
    out = []
    for seg in segments:
        k = SEGMENTS[seg][1]
        out.append(None if k == 0 else
                   point_jacobian(chain, list(poses), k, poses[k - 1][:3, 3])[3:, :])
    return out


def rotations_from_quaternions(quaternions: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) unit quaternions, scalar first."""
    qs = np.asarray(quaternions, dtype=float)
    flat = qs.reshape(-1, 4)
    return Rotation.from_quat(flat, scalar_first=True).as_matrix().reshape(*qs.shape[:-1], 3, 3)


def quaternions_from_rotations(R: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z, w >= 0) of (..., 3, 3) rotations."""
    R = np.asarray(R, dtype=float)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(canonical=True, scalar_first=True)
    return q.reshape(*R.shape[:-2], 4)


@dataclass(frozen=True, eq=False)
class ImuCalibration:
    """Where each IMU sits on its segment, and how its data's world meets ground.

    Attributes:
        labels: (m,) IMU labels in data order ("pelvis_imu", "femur_r_imu", ...).
        segments: (m,) the segment each is on ("pelvis", "thigh", "shank", "foot").
        side: "r" or "l".
        sensor_to_opensim: rad, the space-fixed X-Y-Z angles of the data's world.
        heading_deg: deg, the heading correction found (about ground Y).
        world: (3, 3) data world -> OpenSim ground (heading @ sensor_to_opensim).
        segment_sensor: (m, 3, 3) each sensor's orientation in its segment's frame.
        pose: (5,) rad, the full-leg pose of the static trial.
        residual_deg: (m,) deg, RMS angle between each sensor's static samples and
            their mean (how still the trial was).
        source: where the static trial came from (a file name, "stream").
        posture: the calibration pose's name ("seated", "standing", "supine").
        posture_reason: how it was chosen ("given", or what the trial showed).
        ground_0: (3, 3) the pelvis frame {0}'s axes in ground in the calibration pose.
    """

    labels: tuple[str, ...]
    segments: tuple[str, ...]
    side: str
    sensor_to_opensim: tuple[float, float, float]
    heading_deg: float
    world: np.ndarray
    segment_sensor: np.ndarray
    pose: np.ndarray
    residual_deg: np.ndarray
    source: str = ""
    posture: str = "seated"
    posture_reason: str = "given"
    ground_0: np.ndarray = field(default_factory=lambda: PELVIS_AXES_IN_OPENSIM.copy())

    def to_ground(self, R: np.ndarray) -> np.ndarray:
        """(..., m, 3, 3) measured sensor orientations in the data's world -> in ground
        (heading corrected; a left leg mirrored onto the right)."""
        G = self.world @ np.asarray(R, dtype=float)
        return mirror_rotation(G) if self.side == "l" else G

    def segment_orientations(self, R: np.ndarray) -> np.ndarray:
        """(..., m, 3, 3) the measured orientation in ground of each sensor's segment:
        R_ground_sensor R_segment_sensor^T."""
        return self.to_ground(R) @ np.swapaxes(self.segment_sensor, -1, -2)

    def check_labels(self, labels: Sequence[str], what: str) -> None:
        """ConfigError unless ``labels`` are this calibration's, in its order."""
        if tuple(labels) != self.labels:
            raise ConfigError(
                f"{what} has the IMU columns {list(labels)} but the calibration "
                f"({self.source or 'static trial'}) has {list(self.labels)}: they must match"
            )


def segments_for(labels: Sequence[str], side: str) -> tuple[str, ...]:
    """The segment of each IMU label, or ConfigError naming the labels understood."""
    check_side(side)
    segs = []
    for label in labels:
        seg = segment_of_label(label, side)
        if seg is None:
            known = [imu_label(s, side) for s in SEGMENTS]
            raise ConfigError(
                f"IMU column {label!r} is on no segment of the {side} leg; columns must be "
                f"named <body>_imu, one of {known}"
            )
        segs.append(seg)
    if len(set(segs)) != len(segs):
        raise ConfigError(f"IMU columns {list(labels)} put two IMUs on one segment")
    return tuple(segs)


def calibrate(
    limb: LowerLimb,
    labels: Sequence[str],
    static: np.ndarray,
    *,
    pose: Sequence[float] | None = None,
    posture: str = "auto",
    side: str = "r",
    sensor_to_opensim: Sequence[float] = DEFAULT_SENSOR_TO_OPENSIM,
    base_imu: str | None = DEFAULT_BASE_IMU,
    base_heading_axis: str | None = DEFAULT_HEADING_AXIS,
    source: str = "",
) -> ImuCalibration:
    """Place the IMUs on their segments from a static trial (module docstring).

    Args:
        limb: the leg model whose forward kinematics define the segment frames.
        labels: (m,) IMU labels, ``<body>_imu``.
        static: (K, m, 3, 3) or (m, 3, 3) sensor orientations in the data's world,
            the leg held still in the calibration pose.
        pose: (5,) rad, the full-leg pose held, instead of the posture's (e.g. seated
            with the knee at 60 deg).
        posture: the calibration pose by name (:data:`CALIBRATION_POSES`: "seated",
            "standing", "supine"), which sets the pelvis's attitude in ground and, unless
            ``pose`` is given, the leg's pose; "auto" (default) tells it from the trial
            (:func:`detect_posture`: an upright pelvis is taken as seated).
        side: "r" or "l".
        sensor_to_opensim: rad, space-fixed X-Y-Z angles (OpenSense's rotation).
        base_imu, base_heading_axis: the heading correction's IMU and the axis of it
            that points along ground +X in the pose (forward when upright, toward the
            feet when supine); None for none (the data's heading is then the model's).
    """
    if posture not in POSTURE_CHOICES:
        raise ConfigError(f"posture must be one of {list(POSTURE_CHOICES)}, got {posture!r}")
    labels = tuple(labels)
    segments = segments_for(labels, side)
    R = np.asarray(static, dtype=float)
    if R.ndim == 3:
        R = R[None]
    if R.ndim != 4 or R.shape[1:] != (len(labels), 3, 3):
        raise ConfigError(f"static trial must be (K, {len(labels)}, 3, 3) rotations, got "
                          f"shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ConfigError("static trial has non-finite orientations")
    if pose is not None:
        pose_q = np.asarray(pose, dtype=float)
        if pose_q.shape != (5,) or not np.all(np.isfinite(pose_q)):
            raise ConfigError(f"calibration pose must be 5 finite angles in rad, got {pose!r}")
    means, residual = [], []
    for i in range(len(labels)):
        rot = Rotation.from_matrix(R[:, i])
        mean = rot.mean()
        means.append(mean.as_matrix())
        residual.append(math.degrees(float(np.sqrt(np.mean((mean.inv() * rot).magnitude() ** 2)))))
    mean_R = np.array(means)
    s2o = sensor_to_opensim_matrix(sensor_to_opensim)
    heading = base_imu is not None and base_heading_axis is not None
    if heading and base_imu not in labels:
        raise ConfigError(f"base IMU {base_imu!r} is not among the IMU columns {list(labels)}")
    if heading and base_heading_axis not in HEADING_AXES:
        raise ConfigError(f"base_heading_axis must be one of {list(HEADING_AXES)}, got "
                          f"{base_heading_axis!r}")
    R_base = s2o @ mean_R[labels.index(base_imu)] if heading else None
    if posture == "auto":
        name, reason = detect_posture(R_base, base_heading_axis if heading else None)
    else:
        name, reason = posture, "given"
    chosen = CALIBRATION_POSES[name]
    if pose is None:
        pose_q = chosen.q
    else:
        reason += f"; the leg's pose given ({_deg_text(pose_q)} deg)"
    out = np.flatnonzero((pose_q < limb.q_min - 1e-9) | (pose_q > limb.q_max + 1e-9))
    if out.size:
        j = int(out[0])
        raise ConfigError(
            f"calibration pose {limb.joint_names[j]} = {math.degrees(pose_q[j]):.1f} deg is "
            f"outside its range of motion [{math.degrees(limb.q_min[j]):.1f}, "
            f"{math.degrees(limb.q_max[j]):.1f}] deg"
        )
    world, psi = s2o, 0.0
    if heading:
        try:
            H, psi = heading_rotation(R_base, base_heading_axis)
        except ConfigError as exc:
            raise ConfigError(f"{exc} (in the {name} pose it must point {chosen.heading})"
                              ) from None
        world = H @ s2o
    ground = world @ mean_R
    if side == "l":
        ground = mirror_rotation(ground)
    R_gb = segment_rotations(limb, segments, pose_q, chosen.ground_0)
    seg_sensor = np.swapaxes(R_gb, -1, -2) @ ground
    return ImuCalibration(
        labels=labels, segments=segments, side=side,
        sensor_to_opensim=tuple(float(v) for v in np.asarray(sensor_to_opensim, float)),
        heading_deg=math.degrees(psi), world=world, segment_sensor=seg_sensor,
        pose=pose_q, residual_deg=np.array(residual), source=source,
        posture=name, posture_reason=reason, ground_0=chosen.ground_0,
    )


def _deg_text(q: np.ndarray) -> str:
    return ", ".join(f"{v:g}" for v in np.round(np.degrees(q), 3))


__all__ = [
    "CALIBRATION_POSES",
    "DEFAULT_BASE_IMU",
    "DEFAULT_HEADING_AXIS",
    "DEFAULT_SENSOR_TO_OPENSIM",
    "HEADING_AXES",
    "POSTURE_CHOICES",
    "QUATERNION_NORM_TOLERANCE",
    "SEATED_POSE_DEG",
    "SUPINE_AXES_IN_OPENSIM",
    "CalibrationPose",
    "ImuCalibration",
    "calibrate",
    "detect_posture",
    "heading_rotation",
    "quaternions_from_rotations",
    "rotations_from_quaternions",
    "segment_rotations",
    "segments_for",
    "sensor_to_opensim_matrix",
]
