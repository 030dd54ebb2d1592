"""Make the IMU example: the seated-leg exercise as OpenSense orientation files.

    python examples/imu/make_recording.py      # from the repository root

The motion is ``examples/exercises/seated_leg.mot`` (all five joints move), sampled at
50 Hz for its 14 s; the IMUs are emsmpc's synthetic ones (``emsmpc.sim.imu_sensors``) on
the pelvis, femur, tibia and calcaneus of the right leg of the reference subject: 2 deg
RMS orientation noise, a heading drift of up to 3 deg per sensor, mountings up to 30 deg
off the segment axes, a random heading of the data's world, Z-up sensor data (OpenSense's
sensor_to_opensim_rotations -90, 0, 0), seed 0. The static trial is 1 s seated (hip 90,
knee 90, ankle 0). Quaternions are rounded to 6 decimals (the files stay small; the
reader normalises them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from emsmpc.io.opensim import load_reference
from emsmpc.io.orientation_files import write_orientations
from emsmpc.models import JOINT_NAMES, LowerLimb
from emsmpc.sim.imu_sensors import ImuSensorModel
from emsmpc.sim.scenario import ImuNoise

HERE = Path(__file__).resolve().parent
RATE_HZ = 50.0


def main() -> None:
    limb = LowerLimb()
    reference = load_reference(HERE.parent / "exercises" / "seated_leg.mot", JOINT_NAMES)
    t = np.arange(0.0, reference.period - 0.5 / RATE_HZ, 1.0 / RATE_HZ)
    q, qd, _ = reference(t)
    sensors = ImuSensorModel(limb, ImuNoise(), seed=0)
    _, static = sensors.static_trial(np.radians([90.0, 0.0, 0.0, 90.0, 0.0]), t0=-1.0)
    quats, _ = sensors.record(t, q, qd)
    for name, times, data in (("seated_static.sto", np.arange(static.shape[0]) / 100.0, static),
                              ("seated_leg_orientations.sto", t, quats)):
        rounded = np.round(data, 6)
        path = write_orientations(HERE / name, times, sensors.labels, rounded,
                                  data_rate=100.0 if "static" in name else RATE_HZ)
        print(f"{path} written ({times.size} rows)")


if __name__ == "__main__":
    main()
