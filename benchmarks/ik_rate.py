"""IMU inverse kinematics per frame: our compiled solver, and OpenSim's IMU IK as the peer.

Four IMUs (pelvis, femur, tibia, calcaneus) on the seated-leg exercise (every joint
moving), 100 Hz, 2 deg RMS orientation noise and heading drift, unknown mountings,
calibrated on a static trial; each frame warm-started from the previous one, as a live
stream runs. Timed per frame, warm-up excluded:

- ``solve``: the IK fit alone (:meth:`ImuInverseKinematics.solve`), compiled C and
  CasADi's VM;
- ``frame``: the whole per-frame path of a stream (:meth:`ImuJointAngles.update`:
  checks, quaternions to rotations, calibration, fit, gyro rates), L5 (five joints) and
  K1 (the knee only, the rest locked);
- OpenSim's ``IMUInverseKinematicsTool`` on the same orientation file and model (our leg
  exported as .osim, calibrated by its IMUPlacer), per frame: (T(N frames) - T(1 frame))
  / (N - 1), which takes out its start-up and file reading. It runs in a child process
  (opensim's bundled libcasadi clashes with casadi's) and is skipped without opensim.

Writes ``benchmarks/results/ik_rate.json`` and ``ik_rate.md``; ``--quick`` (2 s of data,
no OpenSim) writes ``ik_rate_quick.*``.

    python benchmarks/ik_rate.py [--quick]
"""

from __future__ import annotations

import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results

from emsmpc.io.opensim import load_reference
from emsmpc.io.orientation_files import write_orientations
from emsmpc.models import JOINT_NAMES, LowerLimb
from emsmpc.sensing import ImuInverseKinematics, ImuJointAngles, calibrate
from emsmpc.sensing import rotations_from_quaternions as to_rotations
from emsmpc.sim.imu_sensors import ImuSensorModel
from emsmpc.sim.scenario import ImuNoise

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 100.0
SEATED = np.radians([90.0, 0.0, 0.0, 90.0, 0.0])
K1_LOCKED = {j: float(SEATED[i]) for i, j in enumerate(JOINT_NAMES) if j != "knee_flexion"}


def recording(limb: LowerLimb, seconds: float):
    """(sensors, static quaternions, t, quaternions, gyro, q) of the exercise."""
    ref = load_reference(ROOT / "examples" / "exercises" / "seated_leg.mot", JOINT_NAMES)
    t = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    q, qd, _ = ref(t)
    sensors = ImuSensorModel(limb, ImuNoise(), seed=0)
    _, static = sensors.static_trial(SEATED, t0=-1.0)
    quats, gyro = sensors.record(t, q, qd)
    return sensors, static, t, quats, gyro, q


def time_frames(angles: ImuJointAngles, t, quats, gyro) -> list[float]:
    out = []
    for k in range(t.size):
        t0 = time.perf_counter()
        angles.update(float(t[k]), quats[k], gyro[k])
        out.append(time.perf_counter() - t0)
    return out


def time_solves(ik: ImuInverseKinematics, cal, quats) -> tuple[list[float], list[int]]:
    Rhat = cal.segment_orientations(to_rotations(quats))
    x = ik.initial_x(SEATED)
    times, its = [], []
    for k in range(Rhat.shape[0]):
        t0 = time.perf_counter()
        res = ik.solve(Rhat[k], x)
        times.append(time.perf_counter() - t0)
        x = res.x
        its.append(res.iterations)
    return times, its


def opensim_per_frame(limb, sensors, static, t, quats) -> dict | None:
    """OpenSim's IMU IK per frame on the same data, or None without opensim."""
    if importlib.util.find_spec("opensim") is None:
        return None
    sys.path.insert(0, str(ROOT / "tests"))
    import opensim_oracle  # the child-process runner of the tests

    from emsmpc.io.osim_model import write_osim

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        cal = write_orientations(d / "static.sto", np.zeros(1), sensors.labels, static[:1])
        motion = write_orientations(d / "motion.sto", t, sensors.labels, quats,
                                    data_rate=RATE_HZ)
        placed = opensim_oracle.run_imu_placer(write_osim(d / "leg.osim", limb,
                                                          default_pose=SEATED),
                                               cal, d / "placed.osim")
        walls = {}
        for n in (1, t.size):
            t0 = time.perf_counter()
            opensim_oracle.run_imu_ik(placed, motion, d / f"out{n}",
                                      time_range=(float(t[0]), float(t[n - 1])))
            walls[n] = time.perf_counter() - t0
    per = (walls[t.size] - walls[1]) / (t.size - 1)
    return {"frames": int(t.size), "wall_1_frame_s": walls[1],
            "wall_all_frames_s": walls[t.size], "per_frame_ms": 1e3 * per}


def markdown(res: dict, path: Path) -> None:
    lines = ["# IMU inverse kinematics per frame", "",
             f"{res['frames']} frames at {RATE_HZ:g} Hz (seated-leg exercise, 2 deg noise, "
             f"drift), warm-started; {res['machine']['platform']}", "",
             "| what | median ms | p99 ms | max ms | frames per s (median) |",
             "|---|---|---|---|---|"]
    for name, r in res["ours"].items():
        s = r["ms"]
        lines.append(f"| {name} | {s['median']:.3f} | {s['p99']:.3f} | {s['max']:.3f} | "
                     f"{1e3 / s['median']:.0f} |")
    os_ = res.get("opensim")
    if os_:
        ratio = os_["per_frame_ms"] / res["ours"]["L5 frame (compiled)"]["ms"]["median"]
        lines += ["", f"OpenSim IMUInverseKinematicsTool on the same file: "
                  f"{os_['per_frame_ms']:.2f} ms per frame ({os_['frames']} frames in "
                  f"{os_['wall_all_frames_s']:.1f} s, 1 frame in {os_['wall_1_frame_s']:.1f} s); "
                  f"ours (whole frame, compiled) is {ratio:.0f}x faster."]
    lines += ["", f"LM iterations per frame: median {res['iterations_median']}, max "
              f"{res['iterations_max']}."]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    args = script_parser(__doc__).parse_args()
    seconds = 2.0 if args.quick else 14.0
    limb = LowerLimb()
    sensors, static, t, quats, gyro, _ = recording(limb, seconds)
    cal = calibrate(limb, sensors.labels, to_rotations(static), pose=SEATED)
    warm = 20
    ours = {}
    for compile_ in (True, False):
        tag = "compiled" if compile_ else "VM"
        ik = ImuInverseKinematics(limb, cal.segments, compile=compile_)
        times, its = time_solves(ik, cal, quats)
        ours[f"L5 solve ({tag})"] = {"ms": quantiles_ms(times[warm:])}
        if compile_:
            iterations = its
        for name, locked in (("L5", None), ("K1", K1_LOCKED)):
            angles = ImuJointAngles(limb, cal, locked=locked, compile=compile_)
            ours[f"{name} frame ({tag})"] = {
                "ms": quantiles_ms(time_frames(angles, t, quats, gyro)[warm:])}
    res = {"machine": machine_info(), "quick": args.quick, "frames": int(t.size),
           "ours": ours, "iterations_median": int(np.median(iterations)),
           "iterations_max": int(np.max(iterations)),
           "opensim": None if args.quick else opensim_per_frame(limb, sensors, static, t,
                                                                quats)}
    args.out.mkdir(parents=True, exist_ok=True)
    write_results(res, args.out, "ik_rate", args.quick, markdown)


if __name__ == "__main__":
    main()
