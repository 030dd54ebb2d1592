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

Besides the tools, the oracle builds standard lower-limb models with OpenSim's own API
(:func:`build_standard_model`: ground -> pelvis -> femur_r -> tibia_r -> talus_r ->
calcn_r, the joints as gait2392 and Rajagopal2015 define them, numbers in
:data:`STANDARD_MODELS`), writes and reads motion files with OpenSim's table classes
(:func:`opensim_write_motion`, :func:`opensim_read_motion`) and sets a model file's
default coordinate values (:func:`set_default_coordinates`; IMUPlacer poses the model
at them). Synthetic IMU trials whose truth is OpenSim coordinates: the sensors'
orientations are OpenSim's body orientations times fixed mountings
(:func:`imu_quaternions`, :func:`random_mountings`; a standing trial's truth:
:func:`hip_circles`); these run in the parent (scipy), the kinematics in the child.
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


def opensim_version() -> str:
    """The version string of the opensim package the child process imports."""
    return _call("version")


def model_summary(model_path: str | Path) -> dict:
    """The model after ``initSystem()``: bodies (mass, mass_center, inertia) and each
    coordinate's range, default value, locked and clamped flags and value in the initial
    state."""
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


# -- standard models built with OpenSim's API ----------------------------------------------

_KNEE_X = (0.0, 0.174533, 0.349066, 0.523599, 0.698132, 0.872665, 1.0472, 1.22173, 1.39626,
           1.5708, 1.74533, 1.91986, 2.0944)
#: Facts and figures of the right leg of two standard OpenSim models, read from the
#: models' files (gait2392_simbody.osim and Rajagopal2015.osim of opensim-org's
#: opensim-models; Rajagopal2016.osim has the same numbers for these joints and bodies):
#: bodies (mass kg, mass centre m, principal moments kg m^2), the hip centre in the
#: pelvis (m), the coordinate ranges (rad) and clamping, the knee, ankle and subtalar
#: joints. Frames' ``orientation`` are body-fixed X-Y-Z angles (rad), as in .osim files.
#: The bodies (the same numbers in both models' files).
_BODIES = {
    "pelvis": (11.777, (-0.0707, 0.0, 0.0), (0.1028, 0.0871, 0.0579)),
    "femur_r": (9.3014, (0.0, -0.17, 0.0), (0.1339, 0.0351, 0.1412)),
    "tibia_r": (3.7075, (0.0, -0.1867, 0.0), (0.0504, 0.0051, 0.0511)),
    "talus_r": (0.1, (0.0, 0.0, 0.0), (0.001, 0.001, 0.001)),
    "calcn_r": (1.25, (0.1, 0.03, 0.0), (0.0014, 0.0039, 0.0041)),
}
STANDARD_MODELS: dict[str, dict] = {
    "gait2392": {
        "bodies": _BODIES,
        "hip_in_pelvis": (-0.0707, -0.0661, 0.0835),
        "ranges": {
            "pelvis_tilt": (-1.57079633, 1.57079633),
            "pelvis_list": (-1.57079633, 1.57079633),
            "pelvis_rotation": (-1.57079633, 1.57079633),
            "hip_flexion_r": (-2.0943951, 2.0943951),
            "hip_adduction_r": (-2.0943951, 2.0943951),
            "hip_rotation_r": (-2.0943951, 2.0943951),
            "knee_angle_r": (-2.0943951, 0.17453293),
            "ankle_angle_r": (-1.57079633, 1.57079633),
            "subtalar_angle_r": (-1.57079633, 1.57079633),
        },
        "clamped": (),
        # knee_r: rotation about the femur's Z (negative in flexion), the tibia's origin
        # moving along the femur's X and Y with the knee angle (natural cubic splines).
        "knee": {
            "kind": "gait2392",
            "tx": ((-2.0944, -1.74533, -1.39626, -1.0472, -0.698132, -0.349066, -0.174533,
                    0.197344, 0.337395, 0.490178, 1.52146, 2.0944),
                   (-0.0032, 0.00179, 0.00411, 0.0041, 0.00212, -0.001, -0.0031, -0.005227,
                    -0.005435, -0.005574, -0.005435, -0.00525)),
            "ty": ((-2.0944, -1.22173, -0.523599, -0.349066, -0.174533, 0.159149, 2.0944),
                   (-0.4226, -0.4082, -0.399, -0.3976, -0.3966, -0.395264, -0.396)),
        },
        # ankle_r, subtalar_r: CustomJoints, one oblique axis each in unrotated frames.
        "ankle": {"kind": "custom", "in_parent": (0.0, -0.43, 0.0),
                  "axes": ((-0.10501355, -0.17402245, 0.97912632), (0.0, 1.0, 0.0),
                           (0.97912632, -0.0, 0.10501355))},
        "subtalar": {"kind": "custom", "in_parent": (-0.04877, -0.04195, 0.00792),
                     "axes": ((0.78717961, 0.60474746, -0.12094949), (0.0, 1.0, 0.0),
                              (-0.12094949, 0.0, -0.78717961))},
    },
    "rajagopal2015": {
        "bodies": _BODIES,
        "hip_in_pelvis": (-0.056276, -0.07849, 0.07726),
        "ranges": {
            "pelvis_tilt": (-1.57079633, 1.57079633),
            "pelvis_list": (-1.57079633, 1.57079633),
            "pelvis_rotation": (-1.57079633, 1.57079633),
            "hip_flexion_r": (-0.52359878, 2.0943951),
            "hip_adduction_r": (-0.87266463, 0.52359878),
            "hip_rotation_r": (-0.6981317, 0.6981317),
            "knee_angle_r": (0.0, 2.0944),
            "ankle_angle_r": (-0.6981317, 0.52359878),
            "subtalar_angle_r": (-0.34906585, 0.34906585),
        },
        "clamped": ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r",
                    "ankle_angle_r", "subtalar_angle_r"),
        # walker_knee_r: offset frames turned so that their X is the flexion axis
        # (positive in flexion); about their Z and Y, and along their Y and Z, the tibia
        # turns and moves with the knee angle (splines over 0..120 deg).
        "knee": {
            "kind": "walker",
            "in_parent": (-0.00809, -0.40796, -0.00275),
            "in_child": (-0.00808954, -0.0035348, -0.00148474),
            "orientation": (-1.64157, 1.44618, 1.5708),
            "rz": (_KNEE_X, (0.0, 0.0126809, 0.0226969, 0.0296054, 0.0332049, 0.0335354,
                             0.0308779, 0.0257548, 0.0189295, 0.011407, 0.00443314,
                             -0.00050475, -0.0016782)),
            "ry": (_KNEE_X, (0.0, 0.059461, 0.109399, 0.150618, 0.18392, 0.210107, 0.229983,
                             0.24435, 0.254012, 0.25977, 0.262428, 0.262788, 0.261654)),
            "ty": (_KNEE_X, (0.0, 0.000479, 0.000835, 0.001086, 0.001251, 0.001346,
                             0.001391, 0.001403, 0.0014, 0.0014, 0.001421, 0.001481,
                             0.001599)),
            "tz": (_KNEE_X, (0.0, 0.000988, 0.001899, 0.002734, 0.003492, 0.004173,
                             0.004777, 0.005305, 0.005756, 0.00613, 0.006427, 0.006648,
                             0.006792)),
        },
        # ankle_r, subtalar_r: PinJoints about the Z of turned offset frames.
        "ankle": {"kind": "pin", "in_parent": (-0.01, -0.4, 0.0),
                  "orientation": (0.175895, -0.105208, 0.0186622)},
        "subtalar": {"kind": "pin", "in_parent": (-0.04877, -0.04195, 0.00792),
                     "orientation": (-1.76819, 0.906223, 1.8196)},
    },
}
#: The coordinates of a standard model built here, in the order of its joints.
STANDARD_COORDINATES: tuple[str, ...] = (
    "pelvis_tilt", "pelvis_list", "pelvis_rotation", "hip_flexion_r", "hip_adduction_r",
    "hip_rotation_r", "knee_angle_r", "ankle_angle_r", "subtalar_angle_r")
#: Knee sign of each standard model (``emsmpc.io.opensim``: ours = knee_sign x OpenSim).
STANDARD_KNEE_SIGN: dict[str, int] = {"gait2392": -1, "rajagopal2015": 1}


def build_standard_model(
    variant: str,
    out_path: str | Path,
    *,
    defaults: Mapping[str, float] | None = None,
    locked: Sequence[str] = ("subtalar_angle_r",),
) -> Path:
    """Build the right leg of ``variant`` ("gait2392" or "rajagopal2015") with OpenSim's
    API (bodies, CustomJoint / PinJoint, SimmSpline couplings; :data:`STANDARD_MODELS`)
    and save it as .osim. ground -> pelvis (CustomJoint ``ground_pelvis``: pelvis_tilt
    about Z, pelvis_list about X, pelvis_rotation about Y, no translations) -> femur_r
    (``hip_r``) -> tibia_r (``knee_r`` / ``walker_knee_r``) -> talus_r (``ankle_r``) ->
    calcn_r (``subtalar_r``). ``defaults``: coordinate -> default value (rad; IMUPlacer
    poses the model there), the others 0; ``locked``: coordinates locked at their default."""
    if variant not in STANDARD_MODELS:
        raise ValueError(f"variant must be one of {list(STANDARD_MODELS)}, got {variant!r}")
    out = Path(out_path).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    _call("build", variant=variant, out_path=str(out),
          defaults={k: float(v) for k, v in (defaults or {}).items()}, locked=list(locked))
    return out


def set_default_coordinates(
    model_path: str | Path,
    out_path: str | Path,
    defaults: Mapping[str, float],
    *,
    locked: Sequence[str] = (),
) -> Path:
    """A copy of the model file with the named coordinates' default values set (rad),
    and ``locked`` coordinates locked at them (IMUPlacer poses a model at its defaults)."""
    out = Path(out_path).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    _call("set_defaults", model_path=str(Path(model_path).resolve()), out_path=str(out),
          defaults={k: float(v) for k, v in defaults.items()}, locked=list(locked))
    return out


def opensim_write_motion(
    path: str | Path,
    times: Sequence[float],
    columns: Mapping[str, Sequence[float]],
    model_path: str | Path,
    *,
    in_degrees: bool = True,
) -> Path:
    """OpenSim writes a motion file: a ``TimeSeriesTable`` of the columns (coordinate ->
    (K,) values in rad, m), its rotational columns turned to degrees by the model's
    ``SimbodyEngine`` when ``in_degrees`` (with ``inDegrees=yes``, as the IK tools write),
    else ``inDegrees=no``; written by ``STOFileAdapter``."""
    out = Path(path).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    _call("write_motion", path=str(out), times=[float(t) for t in times],
          columns={k: [float(v) for v in vals] for k, vals in columns.items()},
          model_path=str(Path(model_path).resolve()), in_degrees=bool(in_degrees))
    return out


def opensim_read_motion(
    path: str | Path, model_path: str | Path,
) -> tuple[np.ndarray, dict[str, np.ndarray], bool]:
    """OpenSim reads a motion file: ``TableProcessor(path).processAndConvertToRadians``
    with the model (rotational coordinates to rad when the file is in degrees). Returns
    (times (K,), label -> (K,) values in rad or m, whether the file said inDegrees=yes)."""
    res = _call("read_motion", path=str(Path(path).resolve()),
                model_path=str(Path(model_path).resolve()))
    return (np.asarray(res["times"]), {k: np.asarray(v) for k, v in res["columns"].items()},
            bool(res["in_degrees"]))


# -- synthetic IMU trials on an OpenSim model -------------------------------------------------

#: The bodies that carry the IMUs of a right-leg trial (OpenSense's column: ``<body>_imu``).
IMU_BODIES: tuple[str, ...] = ("pelvis", "femur_r", "tibia_r", "calcn_r")
#: (3, 3) a pelvis IMU whose z axis is the pelvis's X (forward, horizontal when the pelvis
#: is upright): columns the sensor's x, y, z in the pelvis frame.
PELVIS_Z_FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def random_mountings(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """R_body_sensor (3, 3) of each IMU body: uniformly random, except the pelvis IMU's,
    whose z axis is the pelvis's X (OpenSense's heading axis, horizontal and forward at
    an upright calibration, so that OpenSim's heading correction, which takes the 3-D
    angle of the axis, and ours, its horizontal heading, agree), spun about z at random."""
    from scipy.spatial.transform import Rotation

    out = {}
    for body in IMU_BODIES:
        if body == "pelvis":
            spin = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
            out[body] = PELVIS_Z_FORWARD @ spin
        else:
            out[body] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    return out


def imu_quaternions(
    model_path: str | Path,
    poses: Sequence[Mapping[str, float]],
    mountings: Mapping[str, np.ndarray],
    *,
    noise_deg: float = 0.0,
    rng: np.random.Generator | None = None,
    world_heading: float = 0.0,
    sensor_to_opensim: Sequence[float] = SENSOR_TO_OPENSIM,
) -> np.ndarray:
    """(K, m, 4) unit quaternions (w, x, y, z; w >= 0) of IMUs on the model's bodies for
    each pose (coordinate -> rad): the bodies' orientations in ground from OpenSim's
    kinematics (:func:`body_transforms`) times the mountings R_body_sensor (body -> (3,
    3), m of them, in their order), turned by ``world_heading`` (rad, about ground Y: the
    data world's unknown heading) and into OpenSense's Z-up sensor world (the inverse of
    ``sensor_to_opensim``, space-fixed X-Y-Z angles, rad); with ``noise_deg`` each
    sample times a random rotation of that RMS angle (deg, white, in the sensor frame)."""
    from scipy.spatial.transform import Rotation

    S = Rotation.from_euler("xyz", sensor_to_opensim).as_matrix()
    H = Rotation.from_euler("y", world_heading).as_matrix()
    bodies = list(mountings)
    T = body_transforms(model_path, poses)
    R = np.array([[S.T @ H @ row[b][:3, :3] @ mountings[b] for b in bodies] for row in T])
    K, m = R.shape[:2]
    if noise_deg > 0.0:
        if rng is None:
            raise ValueError("noise_deg > 0 needs an rng")
        sigma = math.radians(noise_deg) / math.sqrt(3.0)
        E = Rotation.from_rotvec(rng.normal(0.0, sigma, (K * m, 3))).as_matrix()
        R = R @ E.reshape(K, m, 3, 3)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat(canonical=True, scalar_first=True)
    return q.reshape(K, m, 4)


def hip_circles(seconds: float, rate_hz: float, knee_deg: tuple[float, float] = (2.0, 20.0)
                ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A standing trial's truth, OpenSim coordinates (rad) at ``rate_hz`` for ``seconds``:
    hip circles (one per 2 s, the radius growing over the first) of flexion 9 + 31 sin
    (-22..40 deg) and adduction -10 + 25 cos (-35..15 deg), with rotation 28 sin (+-28
    deg); the knee over ``knee_deg`` (0.4 Hz; by default 2..20 deg, the leg swung about
    the hip with the knee nearly straight, as a standing hip exercise is done; 5..95 deg
    bends it as far as a walking trial does), the ankle -23..13 deg (0.55 Hz); the pelvis
    tilting (+-4 deg), listing (+-3) and turning (+-6); subtalar 0. Inside the ranges of
    Rajagopal2015 and of emsmpc's leg, with margin (the IK bounds them)."""
    t = np.arange(round(seconds * rate_hz)) / rate_hz
    d = math.pi / 180.0
    k_mid, k_amp = (knee_deg[0] + knee_deg[1]) / 2, (knee_deg[1] - knee_deg[0]) / 2
    ramp = np.minimum(1.0, t / 2.0)
    phi = 2.0 * np.pi * t / 2.0
    return t, {
        "pelvis_tilt": 4 * d * np.sin(2 * np.pi * 0.3 * t),
        "pelvis_list": -3 * d * np.sin(2 * np.pi * 0.2 * t + 1.0),
        "pelvis_rotation": 6 * d * np.sin(2 * np.pi * 0.15 * t),
        "hip_flexion_r": (9 + 31 * ramp * np.sin(phi)) * d,
        "hip_adduction_r": (-10 + 25 * ramp * np.cos(phi)) * d,
        "hip_rotation_r": 28 * d * ramp * np.sin(phi + 0.8),
        "knee_angle_r": (k_mid - k_amp * np.cos(2 * np.pi * 0.4 * t)) * d,
        "ankle_angle_r": (-5 + 18 * np.sin(2 * np.pi * 0.55 * t)) * d,
        "subtalar_angle_r": 0.0 * t,
    }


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
            "clamped": bool(c.getDefaultClamped()),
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


def _spline(osim, knots):
    f = osim.SimmSpline()
    for x, y in zip(*knots, strict=True):
        f.addPoint(x, y)
    return f


def _set_axis(osim, st, index, coordinate, axis, function):
    ta = st.updTransformAxis(index)
    ta.setCoordinateNames(osim.ArrayStr(coordinate, 1) if coordinate else osim.ArrayStr())
    ta.setAxis(osim.Vec3(*axis))
    ta.set_function(function if function is not None else osim.Constant(0.0))  # a copy


def _custom_joint(osim, name, parent, in_parent, child, axes, *, in_child=(0.0, 0.0, 0.0),
                  orientation=(0.0, 0.0, 0.0)):
    """A CustomJoint; ``axes``: six (coordinate or None, axis, function or None) rows,
    rotation1..3 then translation1..3 (None: the constant 0)."""
    st = osim.SpatialTransform()
    for i, (coordinate, axis, function) in enumerate(axes):
        _set_axis(osim, st, i, coordinate, axis, function)
    o = osim.Vec3(*orientation)
    return osim.CustomJoint(name, parent, osim.Vec3(*in_parent), o, child,
                            osim.Vec3(*in_child), o, st)


def _linear(osim):
    return osim.LinearFunction(1.0, 0.0)


_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)


def _w_build(variant: str, out_path: str, defaults: dict[str, float],
             locked: list[str]) -> str:
    osim = _opensim()
    spec = STANDARD_MODELS[variant]
    unknown = sorted((set(defaults) | set(locked)) - set(STANDARD_COORDINATES))
    if unknown:
        raise ValueError(f"no coordinate(s) {unknown} in {variant}")
    model = osim.Model()
    model.setName(f"{variant}_right_leg")
    model.setGravity(osim.Vec3(0.0, -9.80665, 0.0))
    bodies = {}
    for name, (mass, com, moments) in spec["bodies"].items():
        bodies[name] = osim.Body(name, mass, osim.Vec3(*com), osim.Inertia(*moments))
        model.addBody(bodies[name])
    joints = [
        _custom_joint(osim, "ground_pelvis", model.getGround(), (0.0, 0.0, 0.0),
                      bodies["pelvis"],
                      [("pelvis_tilt", _Z, _linear(osim)), ("pelvis_list", _X, _linear(osim)),
                       ("pelvis_rotation", _Y, _linear(osim)),
                       (None, _X, None), (None, _Y, None), (None, _Z, None)]),
        _custom_joint(osim, "hip_r", bodies["pelvis"], spec["hip_in_pelvis"], bodies["femur_r"],
                      [("hip_flexion_r", _Z, _linear(osim)),
                       ("hip_adduction_r", _X, _linear(osim)),
                       ("hip_rotation_r", _Y, _linear(osim)),
                       (None, _X, None), (None, _Y, None), (None, _Z, None)]),
    ]
    knee = spec["knee"]
    if knee["kind"] == "gait2392":
        joints.append(_custom_joint(
            osim, "knee_r", bodies["femur_r"], (0.0, 0.0, 0.0), bodies["tibia_r"],
            [("knee_angle_r", _Z, _linear(osim)), (None, _Y, None), (None, _X, None),
             ("knee_angle_r", _X, _spline(osim, knee["tx"])),
             ("knee_angle_r", _Y, _spline(osim, knee["ty"])), (None, _Z, None)]))
    else:
        joints.append(_custom_joint(
            osim, "walker_knee_r", bodies["femur_r"], knee["in_parent"], bodies["tibia_r"],
            [("knee_angle_r", _X, _linear(osim)),
             ("knee_angle_r", _Z, _spline(osim, knee["rz"])),
             ("knee_angle_r", _Y, _spline(osim, knee["ry"])),
             ("knee_angle_r", _Y, _spline(osim, knee["ty"])),
             ("knee_angle_r", _Z, _spline(osim, knee["tz"])), (None, _X, None)],
            in_child=knee["in_child"], orientation=knee["orientation"]))
    for name, parent, child, coordinate in (("ankle_r", "tibia_r", "talus_r", "ankle_angle_r"),
                                            ("subtalar_r", "talus_r", "calcn_r",
                                             "subtalar_angle_r")):
        j = spec["ankle" if name == "ankle_r" else "subtalar"]
        if j["kind"] == "pin":
            o = osim.Vec3(*j["orientation"])
            joint = osim.PinJoint(name, bodies[parent], osim.Vec3(*j["in_parent"]), o,
                                  bodies[child], osim.Vec3(0.0, 0.0, 0.0), o)
            joint.upd_coordinates(0).setName(coordinate)
        else:
            a1, a2, a3 = j["axes"]
            joint = _custom_joint(osim, name, bodies[parent], j["in_parent"], bodies[child],
                                  [(coordinate, a1, _linear(osim)), (None, a2, None),
                                   (None, a3, None), (None, _X, None), (None, _Y, None),
                                   (None, _Z, None)])
        joints.append(joint)
    for joint in joints:
        model.addJoint(joint)
        for i in range(joint.numCoordinates()):
            c = joint.upd_coordinates(i)
            name = c.getName()
            lo, hi = spec["ranges"][name]
            c.setRangeMin(lo)
            c.setRangeMax(hi)
            c.setDefaultClamped(name in spec["clamped"])
            c.setDefaultValue(defaults.get(name, 0.0))
            c.setDefaultLocked(name in locked)
    model.finalizeConnections()
    model.initSystem()
    model.printToXML(out_path)
    return out_path


def _w_set_defaults(model_path: str, out_path: str, defaults: dict[str, float],
                    locked: list[str]) -> str:
    osim = _opensim()
    model = osim.Model(model_path)
    coords = model.updCoordinateSet()
    for name, value in defaults.items():
        coords.get(name).setDefaultValue(value)
    for name in locked:
        coords.get(name).setDefaultLocked(True)
    model.initSystem()
    model.printToXML(out_path)
    return out_path


def _w_write_motion(path: str, times: list[float], columns: dict[str, list[float]],
                    model_path: str, in_degrees: bool) -> str:
    osim = _opensim()
    labels = list(columns)
    table = osim.TimeSeriesTable()
    table.setColumnLabels(osim.StdVectorString(labels))
    for k, t in enumerate(times):
        row = osim.RowVector(len(labels), 0.0)
        for j, label in enumerate(labels):
            row[j] = columns[label][k]
        table.appendRow(t, row)
    if in_degrees:
        model = osim.Model(model_path)
        model.initSystem()
        model.getSimbodyEngine().convertRadiansToDegrees(table)
    table.addTableMetaDataString("inDegrees", "yes" if in_degrees else "no")
    osim.STOFileAdapter.write(table, path)
    return path


def _w_read_motion(path: str, model_path: str) -> dict:
    osim = _opensim()
    model = osim.Model(model_path)
    model.initSystem()
    raw = osim.TimeSeriesTable(path)
    in_degrees = (raw.hasTableMetaDataKey("inDegrees")
                  and raw.getTableMetaDataAsString("inDegrees").strip().lower() == "yes")
    table = osim.TableProcessor(path).processAndConvertToRadians(model)
    labels = list(table.getColumnLabels())
    times = list(table.getIndependentColumn())
    columns = {label: [table.getDependentColumn(label)[k] for k in range(len(times))]
               for label in labels}
    return {"times": times, "columns": columns, "in_degrees": in_degrees}


_WORKERS = {"version": _w_version, "summary": _w_summary, "transforms": _w_transforms,
            "placer": _w_placer, "ik": _w_ik, "build": _w_build,
            "set_defaults": _w_set_defaults, "write_motion": _w_write_motion,
            "read_motion": _w_read_motion}


if __name__ == "__main__":
    job = json.loads(sys.stdin.read())
    result = _WORKERS[job["fn"]](**job["kwargs"])
    Path(job["out"]).write_text(json.dumps(result))
