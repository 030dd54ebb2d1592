"""The .osim export against OpenSim itself: it loads, its kinematics are ours, and
OpenSense's IMU pipeline (IMUPlacer + IMU inverse kinematics) on noise-free synthetic
IMU data recovers the joint angles that made the data.

OpenSim runs in a child process (see ``tests/opensim_oracle.py``: the opensim wheel's
bundled libcasadi clashes with casadi's, so ``pytest.importorskip("opensim")`` in this
process cannot work); the OpenSim tests skip when opensim is not installed.
"""

from __future__ import annotations

import math
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emsmpc.errors import ConfigError
from emsmpc.io.opensim import OPENSIM_COORDINATES
from emsmpc.io.osim_model import PELVIS_RANGES, osim_model_text, write_osim
from emsmpc.models import LowerLimb
from emsmpc.models.opensim_frames import (
    PELVIS_AXES_IN_OPENSIM,
    PELVIS_COORDINATES,
    SEGMENTS,
    imu_label,
    opensim_body,
    opensim_body_in_link,
    pelvis_rotation,
)

DEG = math.pi / 180.0
#: our joint -> (OpenSim coordinate, sign): ours = sign x OpenSim.
COORD = {m.joint: (f"{m.coordinate}_r", m.sign) for m in OPENSIM_COORDINATES}
#: OpenSim body -> our frame index (0 = the pelvis frame {0}).
BODY_FRAMES = {opensim_body(seg): index for seg, (_, index) in SEGMENTS.items()}
SEGMENT_OF_BODY = {opensim_body(seg): seg for seg in SEGMENTS}
SENSOR_TO_OPENSIM = (-math.pi / 2, 0.0, 0.0)


def osim_values(leg: LowerLimb, q: np.ndarray, pelvis=(0.0, 0.0, 0.0)) -> dict[str, float]:
    """OpenSim coordinate values for our q (rad) and pelvis (tilt, list, rotation)."""
    values = dict(zip(PELVIS_COORDINATES, map(float, pelvis), strict=True))
    for name, qi in zip(leg.joint_names, q, strict=True):
        coord, sign = COORD[name]
        values[coord] = sign * float(qi)
    return values


def ground_poses(leg: LowerLimb, q: np.ndarray, pelvis) -> dict[str, np.ndarray]:
    """Our prediction of each OpenSim body's (4, 4) pose in ground: our forward
    kinematics T_0_k(q) times the constant body frame in the link frame."""
    T_g0 = np.eye(4)
    T_g0[:3, :3] = pelvis_rotation(*pelvis) @ PELVIS_AXES_IN_OPENSIM  # pelvis origin = ground's
    Ts = [np.eye(4), *(np.asarray(T) for T in leg.forward_kinematics(q))]
    return {opensim_body(seg): T_g0 @ Ts[k] @ opensim_body_in_link(leg.chain, seg)
            for seg, (_, k) in SEGMENTS.items()}


# -- the file itself (no OpenSim needed) ----------------------------------------------------


def test_text_has_the_bodies_joints_and_coordinates(leg):
    root = ET.fromstring(osim_model_text(leg))
    model = root.find("Model")
    assert model.get("name") == "emsmpc_leg5"
    assert [b.get("name") for b in model.iter("Body")] == [
        "pelvis", "femur_r", "tibia_r", "calcn_r"]
    assert [j.get("name") for j in model.iter("CustomJoint")] == [
        "ground_pelvis", "hip_r", "knee_r", "ankle_r"]
    assert [c.get("name") for c in model.iter("Coordinate")] == [
        *PELVIS_COORDINATES, "hip_flexion_r", "hip_adduction_r", "hip_rotation_r",
        "knee_angle_r", "ankle_angle_r"]
    assert model.find("gravity").text.split() == ["0.0", "-9.81", "0.0"]


def test_the_hip_is_gait2392s_and_rajagopal2015s(leg):
    """The hip as OpenSim's standard models write it: flexion about Z, adduction about
    X, rotation about Y, coefficients 1, offset frames with their bodies' axes."""
    model = ET.fromstring(osim_model_text(leg)).find("Model")
    hip = next(j for j in model.iter("CustomJoint") if j.get("name") == "hip_r")
    axes = [(ta.find("coordinates").text, ta.find("axis").text.split(),
             ta.find("LinearFunction/coefficients").text.split())
            for ta in hip.iter("TransformAxis") if ta.get("name").startswith("rotation")]
    assert axes == [("hip_flexion_r", ["0.0", "0.0", "1.0"], ["1.0", "0.0"]),
                    ("hip_adduction_r", ["1.0", "0.0", "0.0"], ["1.0", "0.0"]),
                    ("hip_rotation_r", ["0.0", "1.0", "0.0"], ["1.0", "0.0"])]
    for frame in hip.iter("PhysicalOffsetFrame"):
        assert frame.find("orientation").text.split() == ["0.0", "0.0", "0.0"]


def test_bad_poses_and_locks_are_refused(leg):
    with pytest.raises(ConfigError, match="default_pose"):
        osim_model_text(leg, default_pose=[0.0, 0.0])
    with pytest.raises(ConfigError, match="unknown joint"):
        osim_model_text(leg, locked={"elbow": 0.0})
    with pytest.raises(ConfigError, match="knee_flexion"):
        osim_model_text(leg, locked={"knee_flexion": -0.5})
    with pytest.raises(ConfigError, match="hip_flexion"):
        osim_model_text(leg, default_pose=[3.0, 0.0, 0.0, 1.0, 0.0])


# -- OpenSim loads it and agrees ------------------------------------------------------------


def test_model_loads_with_our_inertias_ranges_and_defaults(oracle, leg, tmp_path):
    pose = np.array([80.0, -10.0, 5.0, 70.0, 10.0]) * DEG
    path = write_osim(tmp_path / "leg.osim", leg, default_pose=pose)
    s = oracle.model_summary(path)
    assert s["gravity"] == pytest.approx([0.0, -9.81, 0.0])
    assert list(s["bodies"]) == ["pelvis", "femur_r", "tibia_r", "calcn_r"]
    for body, k in BODY_FRAMES.items():
        if k == 0:
            assert s["bodies"][body]["mass"] > 0.0
            continue
        link = leg.chain.links[k - 1]
        X = np.linalg.inv(opensim_body_in_link(leg.chain, SEGMENT_OF_BODY[body]))
        I = X[:3, :3] @ link.inertia_matrix @ X[:3, :3].T  # about the COM, body axes
        com = X[:3, :3] @ np.asarray(link.com) + X[:3, 3]
        assert s["bodies"][body]["mass"] == pytest.approx(link.mass, rel=1e-15)
        assert s["bodies"][body]["mass_center"] == pytest.approx(list(com), abs=1e-15)
        assert s["bodies"][body]["inertia"] == pytest.approx(
            [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]], abs=1e-15)
        # OpenSim's femur and tibia stand along Y, the foot points along X
        long_axis = {"femur_r": 1, "tibia_r": 1, "calcn_r": 0}[body]
        assert abs(com[long_axis]) > 0.05 and np.delete(com, long_axis) == pytest.approx(0.0)
    coords = s["coordinates"]
    assert len(coords) == 8
    for i, row in enumerate(leg.chain.joints):
        name, sign = COORD[row.name]
        c = coords[name]
        assert c["range"] == pytest.approx(sorted([sign * row.q_min, sign * row.q_max]))
        assert c["default"] == pytest.approx(sign * pose[i], abs=1e-15)
        assert c["value"] == pytest.approx(sign * pose[i], abs=1e-15)
        assert not c["locked"]
    # hip_adduction = -hip_abduction: [-max abduction, -min abduction] = [-40, 20] deg.
    assert coords["hip_adduction_r"]["range"] == pytest.approx([-40 * DEG, 20 * DEG])
    for name in PELVIS_COORDINATES:
        assert coords[name]["range"] == pytest.approx(list(PELVIS_RANGES[name]))
        assert coords[name]["default"] == 0.0
    assert {c["joint"] for c in coords.values()} == {"ground_pelvis", "hip_r", "knee_r",
                                                     "ankle_r"}


def test_default_pose_is_the_seated_posture(oracle, leg, tmp_path):
    coords = oracle.model_summary(write_osim(tmp_path / "leg.osim", leg))["coordinates"]
    expected = osim_values(leg, leg.posture.default_q)
    assert {k: c["default"] for k, c in coords.items()} == pytest.approx(expected, abs=1e-15)
    assert coords["hip_flexion_r"]["default"] == pytest.approx(90 * DEG)
    assert coords["knee_angle_r"]["default"] == pytest.approx(90 * DEG)


def test_forward_kinematics_agree_with_ours(oracle, leg, tmp_path):
    path = write_osim(tmp_path / "leg.osim", leg)
    rng = np.random.default_rng(7)
    qs = [rng.uniform(leg.q_min, leg.q_max) for _ in range(20)]
    pelvis = [rng.uniform([-1.2, -1.2, -3.0], [1.2, 1.2, 3.0]) for _ in range(20)]
    got = oracle.body_transforms(path, [osim_values(leg, q, p) for q, p in zip(qs, pelvis,
                                                                             strict=True)])
    for q, p, bodies in zip(qs, pelvis, got, strict=True):
        want = ground_poses(leg, q, p)
        assert set(bodies) == set(want)
        for body, X in want.items():
            np.testing.assert_allclose(bodies[body][:3, :3], X[:3, :3], atol=1e-10,
                                       err_msg=f"{body} rotation at q={q}, pelvis={p}")
            np.testing.assert_allclose(bodies[body][:3, 3], X[:3, 3], atol=1e-10,
                                       err_msg=f"{body} origin at q={q}, pelvis={p}")
    # The pelvis body's rotation is pelvis_rotation(tilt, list, rotation) itself.
    for p, bodies in zip(pelvis, got, strict=True):
        np.testing.assert_allclose(bodies["pelvis"][:3, :3], pelvis_rotation(*p), atol=1e-12)


def test_locked_coordinates_keep_their_value(oracle, leg, tmp_path):
    locked = {"knee_flexion": 60 * DEG, "ankle_dorsiflexion": -15 * DEG, "pelvis_tilt": 0.1}
    path = write_osim(tmp_path / "leg.osim", leg, locked=locked)
    coords = oracle.model_summary(path)["coordinates"]
    for name, value in locked.items():
        coord, sign = COORD.get(name, (name, 1))
        assert coords[coord]["locked"] and coords[coord]["locked_in_state"]
        assert coords[coord]["default"] == pytest.approx(sign * value, abs=1e-15)
        assert coords[coord]["value"] == pytest.approx(sign * value, abs=1e-15)
    assert not coords["hip_flexion_r"]["locked"]


# -- OpenSense on synthetic IMU data --------------------------------------------------------


def _sensor_world(R_ground_sensor: np.ndarray, sensor_to_opensim=SENSOR_TO_OPENSIM):
    """Orientations in the Z-up sensor world: R_GS = S R_WS, S = Rz(c) Ry(b) Rx(a)."""
    S = Rotation.from_euler("xyz", sensor_to_opensim).as_matrix()
    return S.T @ R_ground_sensor


def _mountings(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """R_body_sensor of each IMU: random, but the pelvis IMU's z along the pelvis's X
    (so that IMUPlacer's heading correction, base axis z, has nothing to correct)."""
    out = {}
    for seg in SEGMENTS:
        if seg == "pelvis":
            z_along_x = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
            R = z_along_x @ Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
        else:
            R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        out[opensim_body(seg)] = R
    return out


def _write_orientations(path, leg, times, qs, pelvis, mountings) -> None:
    """An OpenSense orientation file (quaternions w,x,y,z) of every IMU for q(t)."""
    labels = [imu_label(seg) for seg in SEGMENTS]
    lines = ["DataRate=100", "DataType=Quaternion", "version=3", "OpenSimVersion=4.6",
             "endheader", "\t".join(["time", *labels])]
    for t, q, p in zip(times, qs, pelvis, strict=True):
        poses = ground_poses(leg, q, p)
        cells = [f"{t:.6f}"]
        for body, R_bs in mountings.items():
            R_ws = _sensor_world(poses[body][:3, :3] @ R_bs)
            x, y, z, w = Rotation.from_matrix(R_ws).as_quat()
            cells.append(",".join(f"{v:.17g}" for v in (w, x, y, z)))
        lines.append("\t".join(cells))
    path.write_text("\n".join(lines) + "\n")


def _motion(leg: LowerLimb) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1 s at 100 Hz: knee 30 -> 90 deg, every other joint and the pelvis moving a little."""
    t = np.arange(101) / 100.0
    s = np.sin(2 * np.pi * t)
    q0 = leg.posture.default_q
    qs = np.column_stack([
        q0[0] + 10 * DEG * s,
        q0[1] + 8 * DEG * np.sin(np.pi * t),
        q0[2] - 8 * DEG * s,
        (30 + 60 * t) * DEG,
        q0[4] + 12 * DEG * s,
    ])
    pelvis = np.column_stack([5 * DEG * s, -4 * DEG * s, 20 * DEG * np.sin(np.pi * t)])
    assert np.all(qs >= leg.q_min) and np.all(qs <= leg.q_max)
    return t, qs, pelvis


def test_imu_ik_recovers_our_joint_angles(oracle, leg, tmp_path):
    model = write_osim(tmp_path / "leg.osim", leg)
    mountings = _mountings(np.random.default_rng(3))
    q0 = leg.posture.default_q
    calibration = tmp_path / "calibration.sto"
    _write_orientations(calibration, leg, [0.0, 0.01], [q0, q0], [np.zeros(3)] * 2,
                        mountings)
    calibrated = oracle.run_imu_placer(model, calibration, tmp_path / "calibrated.osim",
                                       sensor_to_opensim=SENSOR_TO_OPENSIM)
    # The placed IMU frames are our mountings.
    placed = ET.parse(calibrated).getroot()
    for frame in placed.iter("PhysicalOffsetFrame"):
        name = frame.get("name")
        if name.endswith("_imu"):
            angles = [float(v) for v in frame.find("orientation").text.split()]
            R = Rotation.from_euler("XYZ", angles).as_matrix()
            np.testing.assert_allclose(R, mountings[name.removesuffix("_imu")], atol=1e-9)

    t, qs, pelvis = _motion(leg)
    motion = tmp_path / "motion.sto"
    _write_orientations(motion, leg, t, qs, pelvis, mountings)
    times, cols = oracle.run_imu_ik(calibrated, motion, tmp_path / "ik",
                                    sensor_to_opensim=SENSOR_TO_OPENSIM)
    np.testing.assert_allclose(times, t, atol=1e-6)
    worst = {}
    for i, name in enumerate(leg.joint_names):
        coord, sign = COORD[name]
        worst[coord] = np.max(np.abs(sign * cols[coord] - qs[:, i])) / DEG
    for j, name in enumerate(PELVIS_COORDINATES):
        worst[name] = np.max(np.abs(cols[name] - pelvis[:, j])) / DEG
    print("worst IK error (deg):", {k: f"{v:.2e}" for k, v in worst.items()})
    assert max(worst.values()) < 0.05, worst

    # A time window and orientation weights pass through to the tool.
    times2, cols2 = oracle.run_imu_ik(calibrated, motion, tmp_path / "ik_window",
                                      time_range=(0.2, 0.5),
                                      weights={"pelvis_imu": 2.0, "calcn_r_imu": 0.5})
    inside = (t >= 0.2 - 1e-9) & (t <= 0.5 + 1e-9)
    np.testing.assert_allclose(times2, t[inside], atol=1e-6)
    knee = COORD["knee_flexion"]
    assert np.max(np.abs(knee[1] * cols2[knee[0]] - qs[inside, 3])) < 0.05 * DEG
