"""OpenSim as a test oracle: its IMU tools (OpenSense) and its kinematics on an .osim.

Every call runs OpenSim in a child Python process (this file run as a script). The
opensim 4.6 wheel ships its own ``libcasadi.so.3.7`` (for Moco), and the casadi 3.8
wheel's library has the same soname but other symbols: whichever is loaded first wins,
and the other package then fails to import (``undefined symbol: _ZN6casadi...``). A
test process has casadi loaded by emsmpc, so ``import opensim`` there is impossible;
the child imports opensim and numpy only. Arguments go to the child as JSON on stdin,
results come back as JSON in a file; the child's console output (OpenSim logs at
level "error" only) is kept for the error message.

What the tools do (opensim-core ``OpenSim/Simulation/OpenSense/IMUPlacer.cpp``,
``OpenSim/Tools/IMUInverseKinematicsTool.cpp``):

* IMUPlacer rotates every calibration quaternion by ``sensor_to_opensim_rotations``
  (space-fixed X, Y, Z angles), then (if ``base_imu_label`` and ``base_heading_axis``
  are set) about ground Y so that the base IMU's heading axis points along the base
  body's X (the 3-D angle between them, not its horizontal part). It poses the model
  at its coordinates' *default values*, takes the first row only, and adds to each
  body ``<body>`` named by a column ``<body>_imu`` an offset frame ``<body>_imu``
  (orientation ``R_ground_body^T R_ground_sensor``, origin at the body's mass centre).
* IMUInverseKinematicsTool rotates the orientations by ``sensor_to_opensim_rotations``
  (no heading correction), tracks every row with accuracy 1e-4 and writes
  ``ik_<orientations file stem>.mot`` into ``results_directory``, rotational
  coordinates in degrees (``inDegrees=yes``).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

#: (a, b, c) rad: OpenSense's default Z-up sensor world to OpenSim's Y-up ground.
SENSOR_TO_OPENSIM = (-math.pi / 2, 0.0, 0.0)


# -- parent side -------------------------------------------------------------------------


def _call(fn: str, **kwargs):
    """Run worker ``fn`` with ``kwargs`` in a child process; its JSON result."""
    with tempfile.TemporaryDirectory(prefix="opensim_oracle_") as tmp:
        out = Path(tmp) / "result.json"
        res = subprocess.run(
            [sys.executable, str(Path(__file__).resolve())],
            input=json.dumps({"fn": fn, "kwargs": kwargs, "out": str(out)}),
            capture_output=True, text=True, cwd=tmp, check=False,
            env={**os.environ, "PYTHONPATH": ""},
        )
        if res.returncode != 0 or not out.exists():
            raise RuntimeError(
                f"OpenSim worker {fn!r} failed (exit {res.returncode}):\n"
                f"{res.stdout[-4000:]}\n{res.stderr[-4000:]}")
        return json.loads(out.read_text())


def opensim_problem() -> str | None:
    """None when a child process can import opensim, else why not (for a skip reason)."""
    try:
        _call("version")
    except RuntimeError as exc:
        return f"opensim cannot be imported: {str(exc).strip().splitlines()[-1]}"
    return None


def model_summary(model_path: str | Path) -> dict:
    """The model after ``initSystem()``: bodies (mass, mass_center, inertia) and each
    coordinate's range, default value, locked flag and value in the initial state."""
    return _call("summary", model_path=str(model_path))


def body_transforms(
    model_path: str | Path, poses: Sequence[Mapping[str, float]],
) -> list[dict[str, np.ndarray]]:
    """For each pose (coordinate name -> value, rad), every body's (4, 4) transform in
    ground after ``realizePosition``."""
    rows = _call("transforms", model_path=str(model_path),
                 poses=[{k: float(v) for k, v in p.items()} for p in poses])
    return [{k: np.asarray(v) for k, v in row.items()} for row in rows]


def run_imu_placer(
    model_path: str | Path,
    calibration_sto: str | Path,
    out_model_path: str | Path,
    *,
    sensor_to_opensim: Sequence[float] = SENSOR_TO_OPENSIM,
    base_imu_label: str = "pelvis_imu",
    base_heading_axis: str = "z",
) -> Path:
    """OpenSense's IMUPlacer on ``model_path`` with the calibration trial; the
    calibrated model (with ``<body>_imu`` frames) is written to ``out_model_path``.
    An empty ``base_imu_label`` or ``base_heading_axis`` turns heading correction off."""
    out = Path(out_model_path).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    _call("placer", model_path=str(Path(model_path).resolve()),
          calibration_sto=str(Path(calibration_sto).resolve()), out_model_path=str(out),
          sensor_to_opensim=[float(v) for v in sensor_to_opensim],
          base_imu_label=base_imu_label, base_heading_axis=base_heading_axis)
    if not out.exists():
        raise RuntimeError(f"IMUPlacer wrote no model to {out}")
    return out


def read_mot(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Times and columns of an OpenSim .mot/.sto; rotational values converted to rad
    when its header says ``inDegrees=yes`` (all columns here are rotations)."""
    lines = Path(path).read_text().splitlines()
    end = next(i for i, ln in enumerate(lines) if ln.strip().lower() == "endheader")
    header = {k.strip().lower(): v.strip() for k, _, v in
              (ln.partition("=") for ln in lines[:end] if "=" in ln)}
    labels = lines[end + 1].split("\t")
    data = np.array([[float(x) for x in ln.split("\t")] for ln in lines[end + 2:] if ln.strip()])
    scale = math.pi / 180.0 if header.get("indegrees", "no").lower().startswith("y") else 1.0
    cols = {lab.strip(): data[:, i] * scale for i, lab in enumerate(labels) if lab != "time"}
    return data[:, labels.index("time")], cols


def run_imu_ik(
    calibrated_model_path: str | Path,
    orientations_sto: str | Path,
    results_dir: str | Path,
    *,
    sensor_to_opensim: Sequence[float] = SENSOR_TO_OPENSIM,
    time_range: tuple[float, float] | None = None,
    weights: Mapping[str, float] | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """OpenSense's IMUInverseKinematicsTool on the calibrated model; (times, coordinate
    -> values in rad) read from the ``ik_<stem>.mot`` it writes into ``results_dir``.
    ``weights``: IMU label -> orientation weight (unlisted IMUs keep weight 1)."""
    results = Path(results_dir).resolve()
    results.mkdir(parents=True, exist_ok=True)
    orientations = Path(orientations_sto).resolve()
    _call("ik", model_path=str(Path(calibrated_model_path).resolve()),
          orientations_sto=str(orientations), results_dir=str(results),
          sensor_to_opensim=[float(v) for v in sensor_to_opensim],
          time_range=None if time_range is None else [float(t) for t in time_range],
          weights={k: float(v) for k, v in (weights or {}).items()})
    return read_mot(results / f"ik_{orientations.stem}.mot")


# -- child side (imports opensim) ----------------------------------------------------------


def _opensim():
    import opensim

    opensim.Logger.setLevelString("error")
    return opensim


def _w_version() -> str:
    return _opensim().GetVersion()


def _w_summary(model_path: str) -> dict:
    osim = _opensim()
    model = osim.Model(model_path)
    state = model.initSystem()
    bodies = {}
    for b in model.getBodySet():
        m = b.getInertia().getMoments()
        p = b.getInertia().getProducts()
        bodies[b.getName()] = {
            "mass": b.getMass(),
            "mass_center": [b.getMassCenter()[i] for i in range(3)],
            "inertia": [m[0], m[1], m[2], p[0], p[1], p[2]],
        }
    coords = {}
    for c in model.getCoordinateSet():
        coords[c.getName()] = {
            "range": [c.getRangeMin(), c.getRangeMax()],
            "default": c.getDefaultValue(),
            "locked": bool(c.getDefaultLocked()),
            "locked_in_state": bool(c.getLocked(state)),
            "value": c.getValue(state),
            "joint": c.getJoint().getName(),
        }
    return {"bodies": bodies, "coordinates": coords,
            "gravity": [model.getGravity()[i] for i in range(3)]}


def _w_transforms(model_path: str, poses: list[dict[str, float]]) -> list[dict]:
    osim = _opensim()
    model = osim.Model(model_path)
    state = model.initSystem()
    coords = model.getCoordinateSet()
    out = []
    for pose in poses:
        for name, value in pose.items():
            coords.get(name).setValue(state, value, False)
        model.realizePosition(state)
        row = {}
        for b in model.getBodySet():
            X = b.getTransformInGround(state)
            R, p = X.R(), X.p()
            T = np.eye(4)
            T[:3, :3] = [[R.get(i, j) for j in range(3)] for i in range(3)]
            T[:3, 3] = [p[i] for i in range(3)]
            row[b.getName()] = T.tolist()
        out.append(row)
    return out


def _w_placer(model_path, calibration_sto, out_model_path, sensor_to_opensim,
              base_imu_label, base_heading_axis) -> str:
    osim = _opensim()
    placer = osim.IMUPlacer()
    placer.set_model_file(model_path)
    placer.set_orientation_file_for_calibration(calibration_sto)
    placer.set_sensor_to_opensim_rotations(osim.Vec3(*sensor_to_opensim))
    placer.set_base_imu_label(base_imu_label)
    placer.set_base_heading_axis(base_heading_axis)
    placer.set_output_model_file(out_model_path)
    placer.run(False)
    return out_model_path


def _w_ik(model_path, orientations_sto, results_dir, sensor_to_opensim, time_range,
          weights) -> str:
    osim = _opensim()
    tool = osim.IMUInverseKinematicsTool()
    tool.set_model_file(model_path)
    tool.set_orientations_file(orientations_sto)
    tool.set_sensor_to_opensim_rotations(osim.Vec3(*sensor_to_opensim))
    tool.set_results_directory(results_dir)
    if time_range is not None:
        tool.set_time_range(0, time_range[0])
        tool.set_time_range(1, time_range[1])
    if weights:
        ws = osim.OrientationWeightSet()
        for label, w in weights.items():
            ws.cloneAndAppend(osim.OrientationWeight(label, w))
        tool.set_orientation_weights(ws)
    tool.run(False)
    return results_dir


_WORKERS = {"version": _w_version, "summary": _w_summary, "transforms": _w_transforms,
            "placer": _w_placer, "ik": _w_ik}


if __name__ == "__main__":
    job = json.loads(sys.stdin.read())
    result = _WORKERS[job["fn"]](**job["kwargs"])
    Path(job["out"]).write_text(json.dumps(result))
