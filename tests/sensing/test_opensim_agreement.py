"""Our IMU inverse kinematics against OpenSim's own (OpenSense) on the same files.

Both read the same orientation files (our writer), calibrate on the same one-row static
trial (OpenSim's IMUPlacer reads one row) in the same seated pose, with OpenSense's
Z-up to Y-up rotation and heading correction on pelvis_imu's z axis, on the same leg
(our model exported as .osim). What differs: OpenSim's solver (Simbody's assembler,
accuracy 1e-4) and objective (squared orientation angles; ours the chordal distance,
equal to O(theta^4)), and OpenSim's heading correction, which takes the 3-D angle of the
base axis where we take its horizontal heading: the two agree only for a horizontal
axis, so the synthetic pelvis IMU's z axis is horizontal here (a tilted one turns
OpenSim's whole calibration about the vertical by the tilt; ours is unaffected).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT
from imu_helpers import EXACT, SEATED
from scipy.spatial.transform import Rotation

from emsmpc.io.imu_files import ik_from_files, ik_motion_columns
from emsmpc.io.opensim import load_reference
from emsmpc.io.orientation_files import write_orientations
from emsmpc.io.osim_model import write_osim
from emsmpc.models import JOINT_NAMES
from emsmpc.sim.imu_sensors import ImuSensorModel
from emsmpc.sim.scenario import ImuNoise

RATE_HZ = 50.0


def _recording(limb, noise: ImuNoise, tmp, seconds: float = 6.0):
    """The seated-leg exercise (every joint moves) as orientation files, and its truth."""
    ref = load_reference(ROOT / "examples" / "exercises" / "seated_leg.mot", JOINT_NAMES)
    t = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    q, qd, _ = ref(t)
    sensors = ImuSensorModel(limb, noise, seed=21)
    # The pelvis IMU's z (its heading axis) horizontal and forward: a roll about it only.
    sensors.segment_sensor[0] = Rotation.from_rotvec([0.0, 0.0, 0.4]).as_matrix()
    _, static = sensors.static_trial(SEATED, duration_s=0.01, t0=-1.0)
    quats, _ = sensors.record(t, q, qd)
    cal = write_orientations(tmp / "static.sto", np.zeros(1), sensors.labels, static[:1],
                             data_rate=RATE_HZ)
    motion = write_orientations(tmp / "motion.sto", t, sensors.labels, quats, data_rate=RATE_HZ)
    return cal, motion, t, q


def _both(oracle, limb, noise, tmp):
    cal, motion, t, q = _recording(limb, noise, tmp)
    ours = ik_from_files(limb, motion, cal)
    model = write_osim(tmp / "leg.osim", limb, default_pose=SEATED)
    placed = oracle.run_imu_placer(model, cal, tmp / "leg_calibrated.osim")
    t_os, cols = oracle.run_imu_ik(placed, motion, tmp / "opensim",
                                   time_range=(float(t[0]), float(t[-1])))
    assert np.allclose(t_os, t)
    mine = ik_motion_columns(ours)
    return t, q, ours, mine, cols


@pytest.mark.parametrize("case", ["exact", "noisy"])
def test_our_ik_agrees_with_opensims_on_the_same_files(oracle, leg, tmp_path, case):
    """Per joint, the RMS difference between our angles and OpenSim's: within 0.05 deg
    on every joint (measured 0.002-0.004 deg; the issue asked 0.5 deg), with 2 deg
    orientation noise and heading drift or without noise, where ours also recovers the
    true motion to 1e-6 deg. (The pelvis coordinates differ by
    the heading: OpenSim's IK leaves the trial's heading uncorrected for its free pelvis
    to absorb, we apply the calibration's heading correction to every frame.)"""
    noise = EXACT if case == "exact" else ImuNoise()
    _, q, ours, mine, cols = _both(oracle, leg, noise, tmp_path)
    bound = 0.05
    diffs = {}
    for name, values in mine.items():
        if name.startswith("pelvis_"):
            continue
        diffs[name] = float(np.degrees(np.sqrt(np.mean((values - cols[name]) ** 2))))
    print(case, "RMS difference ours - OpenSim (deg):", diffs)
    assert len(diffs) == 5
    assert max(diffs.values()) < bound, diffs
    if case == "exact":
        assert np.degrees(np.abs(ours.q - q).max()) < 1e-6
