"""emsmpc's IMU pipeline against OpenSim's own IMUPlacer + IMUInverseKinematicsTool.

Not a timing: agreement. Both read the same orientation files and calibrate on the
same static file, with OpenSense's settings (sensor_to_opensim (-90, 0, 0) deg, heading
correction on pelvis_imu's z axis); per OpenSim column (hip_flexion_r, hip_adduction_r,
hip_rotation_r, knee_angle_r, ankle_angle_r) the RMS difference (deg) and Pearson's r of
emsmpc against OpenSim, and of each against the truth where there is one:

(i) ``standing``: a standing trial whose truth is OpenSim coordinates on an OpenSim model
    (hip circles up to 40 deg of flexion and adduction with rotation, the knee nearly
    straight, 2..20 deg, as a standing hip exercise is done, the ankle -23..13 deg, the
    pelvis moving a little; ``opensim_oracle.hip_circles``; ``standing_bent_knee``: the
    same with the knee bending 5..95 deg, which shows what the knee models' difference
    does to the hip),
    14 s at 100 Hz, seen by four IMUs on OpenSim's bodies (random mountings, the pelvis
    IMU's z forward; 2 deg RMS white orientation noise; the data world turned 70 deg),
    calibrated on 10 static rows at all coordinates 0 (standing: emsmpc with pose 0;
    OpenSim's IMUPlacer at the model's defaults, 0; it reads the first row, emsmpc the
    mean of the rows); also noise-free, and emsmpc with the pelvis and femur IMUs only.
    The model: the right leg of Rajagopal2015 built with OpenSim's API
    (``opensim_oracle.build_standard_model``), or ``--model PATH`` (a real .osim, e.g.
    Rajagopal2015_opensense.osim: the truth is then generated with that model).
(ii) ``seated``: the shipped example ``examples/imu/seated_leg_orientations.sto`` with its
    static trial ``seated_static.sto`` (seated: hip flexion 90, knee 90 deg; OpenSim's
    model given those default coordinate values, IMUPlacer poses it there). The data
    come from emsmpc's leg (``examples/imu/make_recording.py``), so the truth is emsmpc's
    model's (``examples/exercises/seated_leg.mot``) and OpenSim tracks it with its own.
(iii) ``model_differences``: where the models cannot express the same pose: over 0..120
    deg of knee flexion (the other coordinates 0) the tibia's orientation relative to the
    femur and the ankle centre (talus origin) in the femur frame, OpenSim's model against
    emsmpc's 1-DoF knee (a hinge about emsmpc's knee axis through the tibia's origin at 0
    deg, OpenSim's geometry otherwise; also the best-fitting hinge centre, and the
    orientation left after the best-fitting hinge angle); the same for the foot over the
    ankle's range.
(iv) ``reference_files`` (with ``--reference VARIANT=PATH``): the built variant's body
    transforms against the real file's, 200 random poses over the variant's ranges.

OpenSim runs in child processes (``tests/opensim_oracle.py``: the opensim wheel's libcasadi
clashes with casadi's). Results are kept per model: a run replaces its model's entry in
``results/opensim_agreement.json`` and keeps the others, and ``opensim_agreement.md``
shows them all. ``--quick`` (2 s at 50 Hz, the first 2 s of the example, a coarse knee
sweep) writes ``opensim_agreement_quick.*`` with its run only. Without opensim the script
writes a result that says so.

    python benchmarks/opensim_agreement.py [--quick] [--model PATH]
        [--reference gait2392=/path/gait2392.osim --reference rajagopal2015=/path/R.osim]
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from _common import machine_info, script_parser, write_results
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from emsmpc.io.imu_files import ik_from_files, ik_motion_columns
from emsmpc.io.opensim import OPENSIM_COORDINATES, load_reference
from emsmpc.io.orientation_files import OrientationTable, read_orientations, write_orientations
from emsmpc.models import JOINT_NAMES, LowerLimb
from emsmpc.models.opensim_frames import PELVIS_COORDINATES, opensim_body_in_link

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
import opensim_oracle as oracle  # noqa: E402  (the child-process runner of the tests)

DEG = math.pi / 180.0
#: The five OpenSim columns of our joints, in JOINT_NAMES order.
COLUMNS: tuple[str, ...] = tuple(f"{m.coordinate}_r" for m in OPENSIM_COORDINATES)
HIP = COLUMNS[:3]
#: The built model (without --model).
BUILT_VARIANT = "rajagopal2015"
STATIC_ROWS = 10
NOISE_DEG = 2.0
WORLD_HEADING = 70 * DEG
SEATED_Q = np.radians([90.0, 0.0, 0.0, 90.0, 0.0])
EXAMPLE = ROOT / "examples" / "imu"


# -- statistics ---------------------------------------------------------------------------


def agreement(a: np.ndarray, b: np.ndarray) -> dict[str, float | None]:
    """RMS difference (deg; each difference taken in (-180, 180] deg: OpenSim's unclamped
    pelvis angles may come back a turn away) and Pearson's r of two (K,) angle series in
    rad (r None when either is constant: the truth's hip flexion in the seated example)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = np.angle(np.exp(1j * (a - b)))
    rms = float(np.degrees(np.sqrt(np.mean(d ** 2))))
    r = None
    if np.std(a) > 1e-9 and np.std(b) > 1e-9:
        r = float(np.corrcoef(a, b)[0, 1])
    return {"rms_deg": rms, "r": r}


def compare(ours: Mapping[str, np.ndarray], theirs: Mapping[str, np.ndarray] | None,
            truth: Mapping[str, np.ndarray] | None, columns: Sequence[str] = COLUMNS) -> dict:
    """Per column: emsmpc vs OpenSim, emsmpc vs truth, OpenSim vs truth (those given)."""
    out = {}
    for c in columns:
        row = {}
        if theirs is not None:
            row["emsmpc_vs_opensim"] = agreement(ours[c], theirs[c])
        if truth is not None:
            row["emsmpc_vs_truth"] = agreement(ours[c], truth[c])
            if theirs is not None:
                row["opensim_vs_truth"] = agreement(theirs[c], truth[c])
        out[c] = row
    return out


# -- the two pipelines ----------------------------------------------------------------------


def ours_ik(limb: LowerLimb, motion: OrientationTable, static: OrientationTable,
            pose: np.ndarray, posture: str, n_imus: int = 4) -> tuple[dict, float]:
    """(OpenSim column -> (K,) rad, wall time s) of emsmpc's IK (``ik_from_files``) on the
    first ``n_imus`` IMU columns, calibrated on ``static`` in ``pose`` (5,) rad."""
    def first(table: OrientationTable) -> OrientationTable:
        return OrientationTable(table.path, table.time, table.labels[:n_imus],
                                table.quaternions[:, :n_imus], table.data_rate, table.lines,
                                table.header)
    t0 = time.perf_counter()
    run = ik_from_files(limb, first(motion), first(static), pose=pose, posture=posture)
    return ik_motion_columns(run), time.perf_counter() - t0


def opensim_ik(model: Path, static: Path, motion: Path, work: Path,
               t_range: tuple[float, float]) -> tuple[dict, float]:
    """(coordinate -> (K,) rad, wall time s) of OpenSim's IMUPlacer (the model at its
    default coordinates, heading on pelvis_imu z) and IMUInverseKinematicsTool."""
    t0 = time.perf_counter()
    placed = oracle.run_imu_placer(model, static, work / "placed.osim")
    _, cols = oracle.run_imu_ik(placed, motion, work / "ik", time_range=t_range)
    return cols, time.perf_counter() - t0


def knee_sign_of(model: Path) -> int:
    """-1 for a gait2392-like knee (range ends below 30 deg: negative in flexion), else +1."""
    _, hi = oracle.model_summary(model)["coordinates"]["knee_angle_r"]["range"]
    return -1 if hi < 30 * DEG else 1


# -- (i) the standing trial ---------------------------------------------------------------------


def standing(limb: LowerLimb, model: Path, knee_sign: int, work: Path, seconds: float,
             rate: float, knee_deg: tuple[float, float] = (2.0, 20.0)) -> dict:
    """The standing hip-circle trial on ``model``: truth, emsmpc and OpenSim per column,
    with 2 deg noise and noise-free (knee columns compared + in flexion: the model's knee
    coordinate times ``knee_sign``), the knee over ``knee_deg`` (deg)."""
    mountings = oracle.random_mountings(np.random.default_rng(29))
    t, truth = oracle.hip_circles(seconds, rate, knee_deg)
    work = work / f"knee_{knee_deg[0]:g}_{knee_deg[1]:g}"
    poses = [{c: float(v[k]) * (knee_sign if c == "knee_angle_r" else 1)
              for c, v in truth.items()} for k in range(t.size)]
    zero = [{c: 0.0 for c in truth}] * STATIC_ROWS
    labels = [f"{b}_imu" for b in mountings]
    out: dict = {"frames": int(t.size), "rate_hz": rate, "seconds": seconds,
                 "knee_deg": list(knee_deg),
                 "static_rows": STATIC_ROWS, "world_heading_deg": math.degrees(WORLD_HEADING),
                 "truth_range_deg": {c: [float(np.degrees(truth[c].min())),
                                         float(np.degrees(truth[c].max()))] for c in COLUMNS}}
    for noise in (NOISE_DEG, 0.0):
        rng = np.random.default_rng(31)
        kw = {"noise_deg": noise, "rng": rng, "world_heading": WORLD_HEADING}
        d = work / f"standing_{noise:g}"
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        quats = oracle.imu_quaternions(model, poses, mountings, **kw)
        static = oracle.imu_quaternions(model, zero, mountings, **kw)
        truth_s = time.perf_counter() - t0
        motion_f = write_orientations(d / "motion.sto", t, labels, quats, data_rate=rate)
        static_f = write_orientations(d / "static.sto", np.arange(STATIC_ROWS) / 100.0, labels,
                                      static, data_rate=100.0)
        motion, static_t = read_orientations(motion_f), read_orientations(static_f)
        ours, ours_s = ours_ik(limb, motion, static_t, np.zeros(5), "standing")
        two, _ = ours_ik(limb, motion, static_t, np.zeros(5), "standing", n_imus=2)
        theirs, theirs_s = opensim_ik(model, static_f, motion_f, d,
                                      (float(t[0]), float(t[-1])))
        theirs["knee_angle_r"] = knee_sign * theirs["knee_angle_r"]
        out[f"noise_{noise:g}_deg"] = {
            "noise_deg": noise,
            "columns": compare(ours, theirs, truth),
            "pelvis": compare(ours, theirs, truth, PELVIS_COORDINATES),
            "emsmpc_pelvis_femur_only_vs_truth": {
                c: agreement(two[c], truth[c]) for c in (*PELVIS_COORDINATES, *HIP)},
            "wall_s": {"truth_and_files": truth_s, "emsmpc_ik": ours_s,
                       "opensim_placer_and_ik": theirs_s},
        }
    return out


# -- (ii) the shipped seated example ------------------------------------------------------------


def seated(limb: LowerLimb, model: Path, knee_sign: int, work: Path,
           seconds: float | None) -> dict:
    """The shipped seated example (first ``seconds`` only, if given)."""
    motion_f, static_f = EXAMPLE / "seated_leg_orientations.sto", EXAMPLE / "seated_static.sto"
    motion = read_orientations(motion_f)
    if seconds is not None:
        keep = motion.time <= motion.time[0] + seconds
        motion = OrientationTable(motion.path, motion.time[keep], motion.labels,
                                  motion.quaternions[keep], motion.data_rate,
                                  motion.lines[keep], motion.header)
    static = read_orientations(static_f)
    ours, ours_s = ours_ik(limb, motion, static, SEATED_Q, "seated")
    defaults = {"hip_flexion_r": 90 * DEG, "knee_angle_r": knee_sign * 90 * DEG}
    seated_model = oracle.set_default_coordinates(model, work / "seated_model.osim", defaults)
    d = work / "seated"
    d.mkdir(parents=True, exist_ok=True)
    theirs, theirs_s = opensim_ik(seated_model, static_f, motion_f, d,
                                  (float(motion.time[0]), float(motion.time[-1])))
    ref = load_reference(ROOT / "examples" / "exercises" / "seated_leg.mot", JOINT_NAMES)
    q, _, _ = ref(motion.time)
    truth = {f"{m.coordinate}_r": m.sign * q[:, JOINT_NAMES.index(m.joint)]
             for m in OPENSIM_COORDINATES}
    theirs = {c: (knee_sign * v if c == "knee_angle_r" else v) for c, v in theirs.items()}
    R_pelvis = Rotation.from_quat(static.quaternions[0, static.labels.index("pelvis_imu")],
                                  scalar_first=True).as_matrix()
    z_up = Rotation.from_euler("xyz", oracle.SENSOR_TO_OPENSIM).as_matrix() @ R_pelvis[:, 2]
    return {"frames": int(motion.time.size), "files": [str(motion_f.relative_to(ROOT)),
                                                       str(static_f.relative_to(ROOT))],
            "opensim_defaults_deg": {k: math.degrees(v) for k, v in defaults.items()},
            "opensim_knee_sign": knee_sign,
            "pelvis_imu_z_elevation_deg": math.degrees(math.asin(float(z_up[1]))),
            "columns": compare(ours, theirs, truth),
            "wall_s": {"emsmpc_ik": ours_s, "opensim_placer_and_ik": theirs_s}}


# -- (iii) where the models differ ------------------------------------------------------------


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.degrees(Rotation.from_matrix(Ra.T @ Rb).magnitude())


def _best_angle(R_want: np.ndarray, R_of) -> tuple[float, float]:
    """(angle rad, residual deg): the hinge angle whose rotation R_of(angle) is closest to
    R_want, and the angle left between them."""
    res = minimize_scalar(lambda a: _angle_deg(R_of(a), R_want), bounds=(-3.0, 3.0),
                          method="bounded", options={"xatol": 1e-10})
    return float(res.x), float(res.fun)


def model_differences(limb: LowerLimb, model: Path, knee_sign: int, step_deg: float) -> dict:
    """The tibia relative to the femur over 0..120 deg of knee flexion and the foot
    relative to the tibia over the ankle's range: OpenSim's model against our hinges."""
    chain = limb.chain
    B = {s: opensim_body_in_link(chain, s) for s in ("thigh", "shank", "foot")}
    knees = np.arange(0.0, 120.0 + 1e-9, step_deg)
    ankles = np.arange(-40.0, 20.0 + 1e-9, step_deg / 2)

    def pose(**kw: float) -> dict[str, float]:
        return {c: float(kw.get(c, 0.0)) for c in oracle.STANDARD_COORDINATES}

    bodies = oracle.body_transforms(
        model, [pose(knee_angle_r=knee_sign * k * DEG) for k in knees]
        + [pose(ankle_angle_r=a * DEG) for a in ankles])
    kb, ab = bodies[:knees.size], bodies[knees.size:]

    def ours_rel(q: np.ndarray, a: str, b: str, ia: int, ib: int) -> np.ndarray:
        """Our body b in body a (OpenSim's body axes), (4, 4), at q."""
        T = [np.asarray(X) for X in limb.forward_kinematics(q)]
        return np.linalg.inv(T[ia - 1] @ B[a]) @ (T[ib - 1] @ B[b])

    def rel(row: dict, a: str, b: str) -> np.ndarray:
        return np.linalg.inv(row[a]) @ row[b]

    # Knee: OpenSim's tibia and talus origin in the femur; our hinge through the tibia's
    # origin at 0 deg with OpenSim's geometry (the ankle centre at 0 deg carried by it).
    p_knee0 = rel(kb[0], "femur_r", "tibia_r")[:3, 3]
    p_ankle0 = rel(kb[0], "femur_r", "talus_r")[:3, 3]

    def our_knee(theta: float) -> np.ndarray:
        q = np.zeros(5)
        q[3] = theta
        return ours_rel(q, "thigh", "shank", 3, 4)[:3, :3]

    rows, A, y = [], [], []
    for k, row in zip(knees, kb, strict=True):
        R_os = rel(row, "femur_r", "tibia_r")[:3, :3]
        p_os = rel(row, "femur_r", "talus_r")[:3, 3]
        R_h = our_knee(k * DEG)
        p_h = p_knee0 + R_h @ (p_ankle0 - p_knee0)
        angle, residual = _best_angle(R_os, our_knee)
        rows.append({"knee_deg": float(k), "tibia_orientation_deg": _angle_deg(R_h, R_os),
                     "tibia_after_best_angle_deg": residual,
                     "best_angle_deg": math.degrees(angle),
                     "ankle_centre_mm": 1e3 * float(np.linalg.norm(p_h - p_os))})
        A.append(np.eye(3) - R_h)
        y.append(p_os - R_h @ p_ankle0)
    c_fit = np.linalg.lstsq(np.vstack(A), np.concatenate(y), rcond=None)[0]
    for row, k, krow in zip(rows, knees, kb, strict=True):
        R_h = our_knee(k * DEG)
        p_fit = c_fit + R_h @ (p_ankle0 - c_fit)
        p_os = rel(krow, "femur_r", "talus_r")[:3, 3]
        row["ankle_centre_fitted_centre_mm"] = 1e3 * float(np.linalg.norm(p_fit - p_os))

    def our_ankle(theta: float) -> np.ndarray:
        q = np.zeros(5)
        q[4] = theta
        return ours_rel(q, "shank", "foot", 4, 5)[:3, :3]

    ankle_rows = []
    for a, row in zip(ankles, ab, strict=True):
        R_os = rel(row, "tibia_r", "calcn_r")[:3, :3]
        angle, residual = _best_angle(R_os, our_ankle)
        ankle_rows.append({"ankle_deg": float(a),
                           "foot_orientation_deg": _angle_deg(our_ankle(a * DEG), R_os),
                           "foot_after_best_angle_deg": residual,
                           "best_angle_deg": math.degrees(angle)})
    return {"knee": rows, "fitted_knee_centre_in_femur_mm": (1e3 * c_fit).tolist(),
            "tibia_origin_at_0_in_femur_mm": (1e3 * p_knee0).tolist(), "ankle": ankle_rows}


# -- (iv) the built models against real files ---------------------------------------------------


def reference_files(references: Sequence[str], work: Path, count: int) -> list[dict]:
    """Per ``VARIANT=PATH``: the largest |T_built - T_file| per body (rotation entries and
    m) over ``count`` random poses of the variant's ranges (the file's pelvis translations
    0, subtalar 0)."""
    out = []
    rng = np.random.default_rng(0)
    for item in references:
        variant, _, path = item.partition("=")
        built = oracle.build_standard_model(variant, work / f"ref_{variant}.osim")
        spec = oracle.STANDARD_MODELS[variant]["ranges"]
        poses = [{c: (0.0 if c == "subtalar_angle_r" else float(rng.uniform(*spec[c])))
                  for c in oracle.STANDARD_COORDINATES} for _ in range(count)]
        ours = oracle.body_transforms(built, poses)
        theirs = oracle.body_transforms(path, [dict(p, pelvis_tx=0.0, pelvis_ty=0.0,
                                                    pelvis_tz=0.0) for p in poses])
        worst = {b: max(float(np.abs(a[b] - f[b]).max()) for a, f in zip(ours, theirs,
                                                                         strict=True))
                 for b in ours[0]}
        out.append({"variant": variant, "file": path, "poses": count, "largest_diff": worst})
    return out


# -- the report -------------------------------------------------------------------------------


def _cell(x: dict | None) -> str:
    if x is None:
        return "-"
    r = "-" if x["r"] is None else f"{x['r']:.4f}"
    return f"{x['rms_deg']:.2f} / {r}"


def _table(columns: dict, keys: Sequence[tuple[str, str]]) -> list[str]:
    lines = ["| column | " + " | ".join(h for _, h in keys) + " |",
             "|---|" + "---|" * len(keys)]
    for c, row in columns.items():
        lines.append(f"| {c} | " + " | ".join(_cell(row.get(k)) for k, _ in keys) + " |")
    return lines


KEYS = (("emsmpc_vs_opensim", "emsmpc vs OpenSim"), ("emsmpc_vs_truth", "emsmpc vs truth"),
        ("opensim_vs_truth", "OpenSim vs truth"))


def _run_markdown(name: str, run: dict) -> list[str]:
    se, md = run["seated"], run["model_differences"]
    lines = [f"## Model: {name}", "", f"OpenSim {run['opensim_version']}; knee sign "
             f"{run['knee_sign']:+d}; cells: RMS difference (deg) / Pearson r.", ""]
    trials = [(run["standing"], "the knee nearly straight, as a standing hip exercise")]
    if "standing_bent_knee" in run:
        trials.append((run["standing_bent_knee"], "the knee bending as far as in walking: "
                       "what the knee models' difference does to the hip"))
    noises = (f"noise_{NOISE_DEG:g}_deg", "noise_0_deg")
    for st, what, key in [(st, w, k) for st, w in trials for k in noises]:
        r = st[key]
        knee = st.get("knee_deg", [5, 95])
        lines += [f"### (i) Standing hip circles, {st['seconds']:g} s at {st['rate_hz']:g} Hz, "
                  f"knee {knee[0]:g}..{knee[1]:g} deg ({what}), "
                  f"{r['noise_deg']:g} deg orientation noise", "",
                  *_table(r["columns"], KEYS), "",
                  "Pelvis (OpenSim's IK applies no heading correction to the trial: its "
                  f"free pelvis keeps the data world's {st['world_heading_deg']:g} deg, so "
                  "its pelvis angles are not the truth's; the joint angles are relative): "
                  + "; ".join(
                      f"{c} emsmpc vs truth {_cell(v.get('emsmpc_vs_truth'))}, OpenSim vs "
                      f"truth {_cell(v.get('opensim_vs_truth'))}" for c, v in r["pelvis"].items()),
                  "",
                  "emsmpc with the pelvis and femur IMUs only, vs truth: " + ", ".join(
                      f"{c} {_cell(v)}" for c, v in r["emsmpc_pelvis_femur_only_vs_truth"].items()),
                  "", f"Wall time: emsmpc {r['wall_s']['emsmpc_ik']:.1f} s, OpenSim placer + IK "
                  f"{r['wall_s']['opensim_placer_and_ik']:.1f} s.", ""]
    lines += [f"### (ii) The shipped seated example ({se['frames']} frames)", "",
              f"{se['files'][0]} with {se['files'][1]}; OpenSim's model at "
              + ", ".join(f"{k} = {v:g} deg" for k, v in se["opensim_defaults_deg"].items())
              + f" (its knee column times {se['opensim_knee_sign']:+d} below); the pelvis "
              f"IMU's z axis {se['pelvis_imu_z_elevation_deg']:.1f} deg out of the horizontal "
              "in the static trial; truth: examples/exercises/seated_leg.mot (emsmpc's leg "
              "made the data).", "", *_table(se["columns"], KEYS), ""]
    lines += ["### (iii) Where the models differ", "",
              "Knee: OpenSim's tibia relative to its femur against emsmpc's 1-DoF knee (a "
              "hinge about emsmpc's knee axis through the tibia's origin at 0 deg, OpenSim's "
              "geometry): the tibia's orientation at the same knee angle, what is left after "
              "the best hinge angle, and the ankle centre (talus origin) in the femur frame, "
              "also with the best-fitting hinge centre "
              f"({', '.join(f'{v:.1f}' for v in md['fitted_knee_centre_in_femur_mm'])} mm; "
              f"the tibia's origin at 0 deg: "
              f"{', '.join(f'{v:.1f}' for v in md['tibia_origin_at_0_in_femur_mm'])} mm).", "",
              "| knee deg | tibia orientation deg | after best angle deg | best angle deg | "
              "ankle centre mm | with fitted centre mm |", "|---|---|---|---|---|---|"]
    for r in md["knee"]:
        lines.append(f"| {r['knee_deg']:g} | {r['tibia_orientation_deg']:.2f} | "
                     f"{r['tibia_after_best_angle_deg']:.2f} | {r['best_angle_deg']:.2f} | "
                     f"{r['ankle_centre_mm']:.1f} | {r['ankle_centre_fitted_centre_mm']:.1f} |")
    lines += ["", "Ankle: OpenSim's foot (calcn, subtalar 0) relative to its tibia against "
              "emsmpc's ankle hinge.", "",
              "| ankle deg | foot orientation deg | after best angle deg | best angle deg |",
              "|---|---|---|---|"]
    for r in md["ankle"]:
        lines.append(f"| {r['ankle_deg']:g} | {r['foot_orientation_deg']:.2f} | "
                     f"{r['foot_after_best_angle_deg']:.2f} | {r['best_angle_deg']:.2f} |")
    refs = run.get("reference_files") or []
    if refs:
        lines += ["", "### (iv) The built models against the real files", "",
                  "| variant | file | poses | largest abs difference of the 4x4 body transforms "
                  "|", "|---|---|---|---|"]
        for r in refs:
            lines.append(f"| {r['variant']} | {r['file']} | {r['poses']} | " + ", ".join(
                f"{b} {v:.1e}" for b, v in r["largest_diff"].items()) + " |")
    return [*lines, ""]


def markdown(res: dict, path: Path) -> None:
    lines = ["# emsmpc against OpenSim's IMUPlacer + IMUInverseKinematicsTool", "",
             "Same orientation files, same static trial, OpenSense's settings; see the script's "
             "docstring. Generated by benchmarks/opensim_agreement.py.", ""]
    if res.get("skipped"):
        lines.append(f"Skipped: {res['skipped']}")
    for name, run in res.get("runs", {}).items():
        lines += _run_markdown(name, run)
    path.write_text("\n".join(lines) + "\n")


def one_run(limb: LowerLimb, model: Path | None, quick: bool, references: Sequence[str],
            work: Path) -> tuple[str, dict]:
    """(the model's name, its results)."""
    if model is None:
        name = f"{BUILT_VARIANT} built with OpenSim's API (opensim_oracle)"
        model = oracle.build_standard_model(BUILT_VARIANT, work / f"{BUILT_VARIANT}.osim")
    else:
        name = model.name
        model = oracle.set_default_coordinates(
            model, work / "model_standing.osim",
            {c: 0.0 for c in oracle.STANDARD_COORDINATES})
    sign = knee_sign_of(model)
    seconds, rate = (2.0, 50.0) if quick else (14.0, 100.0)
    run = {"model": name, "opensim_version": oracle.opensim_version(), "knee_sign": sign,
           "standing": standing(limb, model, sign, work, seconds, rate),
           "standing_bent_knee": standing(limb, model, sign, work, seconds, rate, (5.0, 95.0)),
           "seated": seated(limb, model, sign, work, 2.0 if quick else None),
           "model_differences": model_differences(limb, model, sign, 60.0 if quick else 10.0),
           "reference_files": reference_files(references, work, 20 if quick else 200)}
    return name, run


def main() -> None:
    parser = script_parser(__doc__)
    parser.add_argument("--model", type=Path, default=None,
                        help="a real .osim (right leg named as in Rajagopal2015/gait2392)")
    parser.add_argument("--reference", action="append", default=[],
                        metavar="VARIANT=PATH", help="check the built VARIANT against PATH")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "opensim_agreement"
    res: dict = {"machine": machine_info(), "quick": args.quick}
    problem = (oracle.opensim_problem() if importlib.util.find_spec("opensim") is not None
               else "opensim is not installed (pip install -e '.[opensim]')")
    if problem:
        res["skipped"] = problem
        write_results(res, args.out, stem, args.quick, markdown)
        return
    old_file = args.out / f"{stem}.json"
    runs = {}
    if not args.quick and old_file.exists():
        runs = json.loads(old_file.read_text()).get("runs", {})
    with tempfile.TemporaryDirectory(prefix="opensim_agreement_") as tmp:
        name, run = one_run(LowerLimb(), args.model, args.quick, args.reference, Path(tmp))
    runs[name] = run
    res["runs"] = runs
    write_results(res, args.out, stem, args.quick, markdown)


if __name__ == "__main__":
    main()
