"""IMU recordings through the inverse kinematics: orientation files in, joint angles out.

    run = ik_from_files(limb, "walk_orientations.sto", calibration="static.sto")
    write_ik_motion("out/ik.mot", run)       # OpenSim coordinates, degrees

The orientation file's columns are matched to our segments by OpenSense's names
(``pelvis_imu``, ``femur_<side>_imu``, ``tibia_<side>_imu``, ``calcn_<side>_imu``);
other columns (the other leg, the torso) are left out and listed in
:attr:`IkRun.ignored`. The calibration is the mean orientation over the calibration
file's rows with the leg in ``pose``; without a calibration file, the orientation file's
first row is the static pose (OpenSense's IMUPlacer likewise reads one row).

The motion file names our angles as OpenSim's coordinates (``emsmpc.io.opensim``'s
mapping and signs, the knee positive in flexion as in Rajagopal2015) plus the pelvis's
three coordinates, so it loads in OpenSim and as an exercise file here.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from emsmpc.errors import ConfigError
from emsmpc.io.opensim import opensim_columns
from emsmpc.io.orientation_files import OrientationTable, read_orientations, write_motion
from emsmpc.io.reference_files import describe_file
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.opensim_frames import PELVIS_COORDINATES, SEGMENTS, check_side, imu_label
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.sensing import (
    DEFAULT_BASE_IMU,
    DEFAULT_HEADING_AXIS,
    DEFAULT_SENSOR_TO_OPENSIM,
    ImuCalibration,
    ImuJointAngles,
    calibrate,
)


@dataclass(frozen=True, eq=False)
class IkRun:
    """Joint angles of a recording.

    Attributes:
        t: (K,) s, the frames' times.
        q: (K, 5) rad, the full leg pose per frame (our joints, ``JOINT_NAMES``).
        qd: (K, n_free) rad/s, the free joints' rates (gyro or filter: ``velocity_source``).
        pelvis: (K, 3) rad, pelvis tilt, list, rotation (OpenSim's coordinates).
        rms_error_deg: (K,) deg, RMS orientation error of the fit per frame.
        solve_time_s: (K,) s, wall time of each frame's IK.
        iterations: (K,) LM iterations per frame.
        calibration: the sensors' placement used.
        labels: the IMU columns used; ignored: the columns left out.
        source: the orientation file.
        velocity_source: "gyro" or "filter".
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    pelvis: np.ndarray
    rms_error_deg: np.ndarray
    solve_time_s: np.ndarray
    iterations: np.ndarray
    calibration: ImuCalibration
    labels: tuple[str, ...]
    ignored: tuple[str, ...] = ()
    source: Path | None = None
    velocity_source: str = "filter"
    free_joints: tuple[str, ...] = field(default=JOINT_NAMES)

    @property
    def side(self) -> str:
        return self.calibration.side


def imu_columns(table: OrientationTable, side: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(the columns on our segments, in segment order; the other columns), or a
    ConfigError naming the file and the columns it would need."""
    check_side(side)
    wanted = [imu_label(s, side) for s in SEGMENTS]
    used = tuple(lab for lab in wanted if lab in table.labels)
    if len(used) < 2 or imu_label("pelvis", side) not in used:
        where = describe_file(table.path) if table.path else "the orientation table"
        raise ConfigError(
            f"{where} has the IMU columns {list(table.labels)}; IMU inverse kinematics of "
            f"the {side} leg needs pelvis_imu and at least one of {wanted[1:]}"
        )
    return used, tuple(lab for lab in table.labels if lab not in used)


def _table(source: str | Path | OrientationTable) -> OrientationTable:
    return source if isinstance(source, OrientationTable) else read_orientations(source)


def calibration_from_file(
    limb: LowerLimb,
    source: str | Path | OrientationTable,
    labels: Sequence[str],
    *,
    first_row_only: bool = False,
    pose: Sequence[float] | None = None,
    posture: str = "auto",
    side: str = "r",
    sensor_to_opensim: Sequence[float] = DEFAULT_SENSOR_TO_OPENSIM,
    base_imu: str | None = DEFAULT_BASE_IMU,
    base_heading_axis: str | None = DEFAULT_HEADING_AXIS,
) -> ImuCalibration:
    """The calibration on a static trial file (all its rows, or the first only)."""
    table = _table(source)
    where = describe_file(table.path) if table.path else "the calibration table"
    missing = [lab for lab in labels if lab not in table.labels]
    if missing:
        raise ConfigError(
            f"calibration {where} does not match the recording: it has no column "
            f"{', '.join(missing)} (it has {', '.join(table.labels)})"
        )
    R = table.rotations()[:, [table.labels.index(lab) for lab in labels]]
    if first_row_only:
        R = R[:1]
    return calibrate(limb, labels, R, pose=pose, posture=posture, side=side,
                     sensor_to_opensim=sensor_to_opensim,
                     base_imu=base_imu, base_heading_axis=base_heading_axis,
                     source=str(table.path or "table"))


def ik_from_files(
    limb: LowerLimb,
    orientations: str | Path | OrientationTable,
    calibration: str | Path | OrientationTable | None = None,
    *,
    side: str = "r",
    pose: Sequence[float] | None = None,
    posture: str = "auto",
    sensor_to_opensim: Sequence[float] = DEFAULT_SENSOR_TO_OPENSIM,
    base_imu: str | None = DEFAULT_BASE_IMU,
    base_heading_axis: str | None = DEFAULT_HEADING_AXIS,
    locked: Mapping[str, float] | None = None,
    weights: Mapping[str, float] | None = None,
    progress: bool = False,
) -> IkRun:
    """IMU inverse kinematics of a recording, frame by frame (module docstring).

    Args:
        limb: the leg model (the subject's).
        orientations: the recording (.sto, quaternions) or its table.
        calibration: a static-trial file, default the recording's first row.
        side: "r" or "l".
        pose: (5,) rad, the static trial's leg pose instead of the posture's.
        posture: the calibration pose by name ("seated", "standing", "supine") or "auto"
            (told from the trial where it can be: :func:`emsmpc.sensing.calibrate`).
        sensor_to_opensim, base_imu, base_heading_axis: OpenSense's settings
            (:func:`emsmpc.sensing.calibrate`).
        locked: joint name -> angle (rad) held fixed.
        weights: IMU label -> weight (default 1 each).
        progress: print a line every 10 % of the frames.
    """
    table = _table(orientations)
    labels, ignored = imu_columns(table, side)
    if calibration is None:
        cal = calibration_from_file(limb, table, labels, first_row_only=True, pose=pose,
                                    posture=posture,
                                    side=side, sensor_to_opensim=sensor_to_opensim,
                                    base_imu=base_imu, base_heading_axis=base_heading_axis)
    else:
        cal = calibration_from_file(limb, calibration, labels, pose=pose, posture=posture,
                                    side=side,
                                    sensor_to_opensim=sensor_to_opensim, base_imu=base_imu,
                                    base_heading_axis=base_heading_axis)
    w = None
    if weights is not None:
        unknown = sorted(set(weights) - set(labels))
        if unknown:
            raise ConfigError(f"weights name IMU columns {unknown} that are not used; used "
                              f"are {list(labels)}")
        w = [float(weights.get(lab, 1.0)) for lab in labels]
    angles = ImuJointAngles(limb, cal, locked=locked, weights=w)
    cols = [table.labels.index(lab) for lab in labels]
    K = table.time.size
    q, pelvis = np.zeros((K, 5)), np.zeros((K, 3))
    qd = np.zeros((K, angles.ik.nf))
    err, times, its = np.zeros(K), np.zeros(K), np.zeros(K, dtype=int)
    every = max(1, K // 10)
    for k in range(K):
        t0 = time.perf_counter()
        m = angles.update(float(table.time[k]), table.quaternions[k, cols])
        times[k] = time.perf_counter() - t0
        if angles.fault:  # the reader has checked every cell: this is a bug, say it
            raise ConfigError(f"{describe_file(table.path) if table.path else 'table'} line "
                              f"{table.lines[k] if table.lines.size else k}: {angles.fault}")
        res = angles.last
        assert res is not None
        q[k], pelvis[k], qd[k] = res.q, res.x[:3], m.qd
        err[k], its[k] = res.rms_error_deg, res.iterations
        if progress and ((k + 1) % every == 0 or k + 1 == K):
            print(f"  frame {k + 1} / {K}: RMS orientation error {err[k]:.2f} deg, "
                  f"{1e6 * times[k]:.0f} us", flush=True)
    return IkRun(t=table.time.copy(), q=q, qd=qd, pelvis=pelvis, rms_error_deg=err,
                 solve_time_s=times, iterations=its, calibration=cal, labels=labels,
                 ignored=ignored, source=table.path, velocity_source=angles.velocity_source,
                 free_joints=angles.free_joints)


def ik_motion_columns(run: IkRun) -> dict[str, np.ndarray]:
    """OpenSim coordinate -> (K,) rad: the pelvis's three, then our five joints mapped
    (name with the side's suffix, OpenSim = sign x ours)."""
    cols = {name: run.pelvis[:, i] for i, name in enumerate(PELVIS_COORDINATES)}
    cols.update(opensim_columns(JOINT_NAMES, run.q, side=run.side))
    return cols


def write_ik_motion(path: str | Path, run: IkRun) -> Path:
    """The joint angles as an OpenSim motion file (degrees), loadable by OpenSim and
    by :func:`emsmpc.io.load_reference`."""
    return write_motion(path, run.t, ik_motion_columns(run), in_degrees=True, name="ik")


def ik_summary_text(run: IkRun) -> str:
    """A few lines: frames, the calibration, accuracy of the fit, time per frame."""
    K = run.t.size
    rate = (K - 1) / (run.t[-1] - run.t[0]) if K > 1 else math.nan
    lines = [
        f"IMU inverse kinematics of {run.source or 'a table'} ({run.side} leg)",
        f"  frames: {K} over {run.t[-1] - run.t[0]:.2f} s ({rate:.1f} Hz); IMUs used: "
        f"{', '.join(run.labels)}" + (f"; ignored: {', '.join(run.ignored)}" if run.ignored
                                      else ""),
        f"  calibration: {run.calibration.source}, heading correction "
        f"{run.calibration.heading_deg:.1f} deg, static spread "
        f"{', '.join(f'{v:.2f}' for v in run.calibration.residual_deg)} deg",
        f"  calibration pose: {run.calibration.posture} ("
        + ", ".join(f"{j} {v:g}" for j, v in zip(
            JOINT_NAMES, np.round(np.degrees(run.calibration.pose), 3), strict=True))
        + f" deg), {run.calibration.posture_reason}",
        f"  RMS orientation error of the fit: median {np.median(run.rms_error_deg):.3f} deg, "
        f"max {np.max(run.rms_error_deg):.3f} deg",
        f"  time per frame: median {1e6 * np.median(run.solve_time_s):.0f} us, p99 "
        f"{1e6 * np.percentile(run.solve_time_s, 99):.0f} us; LM iterations median "
        f"{int(np.median(run.iterations))}",
        f"  joint rates from: {run.velocity_source}",
        "  range over the recording (deg): " + ", ".join(
            f"{j} {np.degrees(run.q[:, i].min()):.1f}..{np.degrees(run.q[:, i].max()):.1f}"
            for i, j in enumerate(JOINT_NAMES)),
    ]
    return "\n".join(lines)


__all__ = [
    "IkRun",
    "calibration_from_file",
    "ik_from_files",
    "ik_motion_columns",
    "ik_summary_text",
    "imu_columns",
    "write_ik_motion",
]
