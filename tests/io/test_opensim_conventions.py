"""Our conventions against OpenSim's own, on standard models OpenSim builds itself.

The oracle builds the right leg of gait2392 and of Rajagopal2015 with OpenSim's API
(``opensim_oracle.build_standard_model``: their hip_r exactly, gait2392's knee with its
coupled translations, Rajagopal2015's walker knee with its coupled rotations and
translations, the oblique ankle axes) and runs every OpenSim step in a child process
(see ``tests/opensim_oracle.py``). Checked here:

* the hip: for any pose, also with large simultaneous flexion, adduction and rotation
  and the pelvis tilted, listed and turned, the femur's orientation relative to the
  pelvis that OpenSim computes from its coordinates is the one our chain computes from
  the same coordinates mapped by ``OPENSIM_COORDINATES`` (and the seed paper's order,
  ``paper_leg5_chain``, is many degrees off there, though right at 90 deg of flexion
  with rotation or abduction 0);
* files: coordinates written by OpenSim (``STOFileAdapter``, degrees as IK writes them,
  and radians) read by ``load_reference``, written back by the writer of ``emsmpc ik``
  (``write_ik_motion``) and read by OpenSim are the coordinates OpenSim wrote;
* IMUs: a standing trial whose truth is Rajagopal2015's coordinates, seen by IMUs on
  OpenSim's bodies, through our calibration and IK.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emsmpc.io.imu_files import IkRun, ik_from_files, ik_motion_columns, write_ik_motion
from emsmpc.io.opensim import OPENSIM_COORDINATES, load_reference, read_storage
from emsmpc.io.orientation_files import OrientationTable, read_orientations, write_orientations
from emsmpc.models import JOINT_NAMES, LowerLimb
from emsmpc.models.chain import paper_leg5_chain
from emsmpc.models.opensim_frames import (
    PELVIS_AXES_IN_OPENSIM,
    PELVIS_COORDINATES,
    opensim_body_in_link,
    pelvis_rotation,
)
from emsmpc.sensing import calibrate

DEG = math.pi / 180.0
VARIANTS = ("gait2392", "rajagopal2015")
#: Our joints' OpenSim columns, in JOINT_NAMES order.
COLUMNS = tuple(f"{m.coordinate}_r" for m in OPENSIM_COORDINATES)
HIP = COLUMNS[:3]
#: The paper chain's q order in terms of ours (rotation, abduction, flexion, knee, ankle).
PAPER_ORDER = [JOINT_NAMES.index(j) for j in ("hip_rotation", "hip_abduction", "hip_flexion",
                                              "knee_flexion", "ankle_dorsiflexion")]


@pytest.fixture(scope="module")
def models(oracle, tmp_path_factory) -> dict[str, str]:
    """variant -> the .osim OpenSim built (all defaults 0, subtalar locked)."""
    d = tmp_path_factory.mktemp("standard_models")
    return {v: str(oracle.build_standard_model(v, d / f"{v}.osim")) for v in VARIANTS}


@pytest.fixture(scope="module")
def paper_leg(leg) -> LowerLimb:
    return LowerLimb(leg.subject, chain=paper_leg5_chain(leg.segments,
                                                         leg.subject.hip_half_width_m))


def our_q(coords: dict[str, float], knee_sign: int) -> np.ndarray:
    """(5,) rad: our q of OpenSim coordinates (ours = sign x OpenSim)."""
    return np.array([m.sign * (knee_sign if m.joint == "knee_flexion" else 1)
                     * coords[f"{m.coordinate}_r"] for m in OPENSIM_COORDINATES])


def our_femur(limb: LowerLimb, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(femur in the pelvis body, femur in ground up to the pelvis) (3, 3): our
    T_0_3(q) times OpenSim's femur frame in {3}, seen from OpenSim's pelvis frame."""
    R03 = np.asarray(limb.forward_kinematics(q)[2])[:3, :3]
    P = opensim_body_in_link(limb.chain, "pelvis")[:3, :3]
    F = opensim_body_in_link(limb.chain, "thigh")[:3, :3]
    return P.T @ R03 @ F, R03 @ F


def angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.degrees(Rotation.from_matrix(Ra.T @ Rb).magnitude())


def clipped(variant: str, oracle, pose: dict[str, float]) -> dict[str, float]:
    """The pose inside the model's ranges (a clamped coordinate would be clamped by
    OpenSim anyway; 40 deg of hip rotation is 8e-10 rad above Rajagopal2015's bound)."""
    ranges = oracle.STANDARD_MODELS[variant]["ranges"]
    return {k: float(np.clip(v, *ranges[k])) for k, v in pose.items()}


def hip_pose(flexion: float, adduction: float, rotation: float,
             pelvis=(0.2, -0.15, 0.6), knee: float = 0.0, ankle: float = 0.1) -> dict:
    """OpenSim coordinates (rad) from hip angles in deg; the pelvis tilted, listed, turned."""
    return {**dict(zip(PELVIS_COORDINATES, pelvis, strict=True)),
            "hip_flexion_r": flexion * DEG, "hip_adduction_r": adduction * DEG,
            "hip_rotation_r": rotation * DEG, "knee_angle_r": knee, "ankle_angle_r": ankle,
            "subtalar_angle_r": 0.0}


#: Large simultaneous hip angles (flexion, adduction, rotation) deg, standing to seated.
LARGE = [(60, 30, 40), (60, -30, -40), (0, 30, 40), (20, -45, 35), (-25, 25, -35),
         (90, 30, 40), (90, -40, -30), (110, 20, 30)]
#: Seated poses where the paper's order is right: flexion 90 with rotation or abduction 0.
PAPER_EXACT = [(90, 30, 0), (90, -40, 0), (90, 0, 40), (90, 0, -35)]


def random_poses(variant: str, oracle, count: int, seed: int) -> list[dict[str, float]]:
    ranges = oracle.STANDARD_MODELS[variant]["ranges"]
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        pose = {c: float(rng.uniform(*ranges[c])) for c in oracle.STANDARD_COORDINATES}
        pose.update({c: float(rng.uniform(-1.0, 1.0)) for c in PELVIS_COORDINATES})
        pose["subtalar_angle_r"] = 0.0
        out.append(pose)
    return out


# -- the models OpenSim builds -----------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_built_models_have_the_standard_coordinates(oracle, tmp_path, variant):
    """The coordinates, ranges, clamping and locks of the model's right leg, and default
    values as asked (IMUPlacer poses the model at them); the bodies' masses."""
    spec = oracle.STANDARD_MODELS[variant]
    defaults = {"hip_flexion_r": 90 * DEG, "knee_angle_r": oracle.STANDARD_KNEE_SIGN[variant]
                * 90 * DEG}
    path = oracle.build_standard_model(variant, tmp_path / "m.osim", defaults=defaults)
    s = oracle.model_summary(path)
    assert list(s["coordinates"]) == list(oracle.STANDARD_COORDINATES)
    assert {b: v["mass"] for b, v in s["bodies"].items()} == {
        b: v[0] for b, v in spec["bodies"].items()}
    for name, c in s["coordinates"].items():
        assert c["range"] == pytest.approx(spec["ranges"][name], abs=0), name
        assert c["default"] == pytest.approx(defaults.get(name, 0.0), abs=1e-15), name
        assert c["value"] == pytest.approx(defaults.get(name, 0.0), abs=1e-15), name
        assert c["locked"] == (name == "subtalar_angle_r"), name
        assert c["clamped"] == (name in spec["clamped"]), name
    knee_joint = {"gait2392": "knee_r", "rajagopal2015": "walker_knee_r"}[variant]
    assert s["coordinates"]["knee_angle_r"]["joint"] == knee_joint
    assert s["coordinates"]["hip_flexion_r"]["joint"] == "hip_r"


def test_the_knees_couple_as_the_models_do(oracle, models):
    """gait2392's knee turns about the femur's Z only (its tibia moves along splines);
    Rajagopal2015's walker knee also turns the tibia about other axes: by 90 deg of
    flexion its orientation is 11.2 deg from a hinge's (benchmarks/opensim_agreement.py
    measures it over the range)."""
    off = {}
    for variant in VARIANTS:
        sign = oracle.STANDARD_KNEE_SIGN[variant]
        poses = [{"knee_angle_r": sign * k * DEG} for k in (0.0, 90.0)]
        rows = oracle.body_transforms(models[variant], poses)
        rel = [np.linalg.inv(r["femur_r"]) @ r["tibia_r"] for r in rows]
        hinge = Rotation.from_euler("z", -90, degrees=True).as_matrix()
        off[variant] = angle_deg(rel[1][:3, :3], hinge)
        moved = 1e3 * np.linalg.norm(rel[1][:3, 3] - rel[0][:3, 3])
        print(variant, f"tibia {off[variant]:.2f} deg from the hinge, origin moved {moved:.1f} mm")
        assert moved > 1.0  # both knees translate with the angle
    assert off["gait2392"] < 1e-9
    assert 10.0 < off["rajagopal2015"] < 13.0


# -- the hip: OpenSim's femur is ours ---------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_femur_relative_to_the_pelvis_is_opensims(oracle, models, leg, paper_leg,
                                                      variant):
    """To 1e-9 (measured 1e-15) at large simultaneous hip angles and 40 random poses
    over the model's ranges (pelvis turned too), with the variant's knee sign. The seed
    paper's order (``paper_leg5_chain``) is > 10 deg off at the large poses (measured
    16-72 deg) and right (1e-7; measured 0) at flexion 90 with rotation or abduction 0."""
    sign = oracle.STANDARD_KNEE_SIGN[variant]
    large = [clipped(variant, oracle, hip_pose(*h, knee=sign * 0.7)) for h in LARGE]
    exact = [clipped(variant, oracle, hip_pose(*h, knee=sign * 0.3)) for h in PAPER_EXACT]
    rand = random_poses(variant, oracle, 40, seed=11)
    poses = large + exact + rand
    got = oracle.body_transforms(models[variant], poses)
    worst, paper = 0.0, []
    for pose, bodies in zip(poses, got, strict=True):
        R_pelvis, R_femur = bodies["pelvis"][:3, :3], bodies["femur_r"][:3, :3]
        pelvis = [pose[c] for c in PELVIS_COORDINATES]
        np.testing.assert_allclose(R_pelvis, pelvis_rotation(*pelvis), atol=1e-12)
        q = our_q(pose, sign)
        rel, R0f = our_femur(leg, q)
        np.testing.assert_allclose(rel, R_pelvis.T @ R_femur, atol=1e-9,
                                   err_msg=f"{variant} femur in pelvis at {pose}")
        # and in ground: our pelvis frame {0} is OpenSim's pelvis turned by our axes
        R_g0 = pelvis_rotation(*pelvis) @ PELVIS_AXES_IN_OPENSIM
        np.testing.assert_allclose(R_g0 @ R0f, R_femur, atol=1e-9)
        worst = max(worst, float(np.abs(rel - R_pelvis.T @ R_femur).max()))
        paper_rel, _ = our_femur(paper_leg, q[PAPER_ORDER])
        paper.append(angle_deg(paper_rel, R_pelvis.T @ R_femur))
    print(f"{variant}: largest |ours - OpenSim| {worst:.1e}; paper order off by (deg)",
          np.round(paper[:len(large) + len(exact)], 2))
    n = len(large)
    assert min(paper[:n]) > 10.0, paper[:n]
    assert max(paper[n:n + len(exact)]) < 1e-7, paper[n:n + len(exact)]
    assert np.median(paper[n + len(exact):]) > 10.0


# -- files: OpenSim -> emsmpc -> OpenSim --------------------------------------------------


def _identity_calibration(limb: LowerLimb):
    """A calibration for an IkRun of given angles (only its side is used by the writer)."""
    return calibrate(limb, ("pelvis_imu", "femur_r_imu"), np.tile(np.eye(3), (2, 1, 1)),
                     pose=np.zeros(5), posture="standing", base_imu=None,
                     base_heading_axis=None)


@pytest.mark.parametrize("in_degrees", [True, False], ids=["degrees", "radians"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_opensim_motion_files_round_trip(oracle, models, leg, tmp_path, variant, in_degrees):
    """OpenSim writes random coordinates (60 frames over the model's ranges), emsmpc
    reads them (load_reference with the model's knee sign), writes them back with the
    writer of ``emsmpc ik`` and OpenSim reads that: the same coordinates to 1e-9 rad
    (the knee in Rajagopal2015's sign: ``write_ik_motion`` writes + flexion whatever
    model the data came from). Our femur on the q read is OpenSim's, 1e-9."""
    sign = oracle.STANDARD_KNEE_SIGN[variant]
    poses = random_poses(variant, oracle, 60, seed=5 + in_degrees)
    t = np.arange(len(poses)) * 0.01
    cols = {c: np.array([p[c] for p in poses]) for c in oracle.STANDARD_COORDINATES}
    written = oracle.opensim_write_motion(tmp_path / "opensim.mot", t, cols, models[variant],
                                          in_degrees=in_degrees)
    header = written.read_text().split("endheader")[0]
    assert f"inDegrees={'yes' if in_degrees else 'no'}" in header

    ref = load_reference(written, JOINT_NAMES, knee_sign=sign)
    q_want = np.array([our_q(p, sign) for p in poses])
    np.testing.assert_allclose(ref.t, t, atol=1e-12)
    np.testing.assert_allclose(ref.q, q_want, atol=1e-9, rtol=0)
    table = read_storage(written)
    unit = DEG if table.in_degrees else 1.0
    pelvis = np.column_stack([table.column(c) * unit for c in PELVIS_COORDINATES])
    np.testing.assert_allclose(pelvis, np.column_stack([cols[c] for c in PELVIS_COORDINATES]),
                               atol=1e-9, rtol=0)

    K = t.size
    run = IkRun(t=t, q=ref.q, qd=np.zeros((K, 5)), pelvis=pelvis, rms_error_deg=np.zeros(K),
                solve_time_s=np.zeros(K), iterations=np.zeros(K, dtype=int),
                calibration=_identity_calibration(leg), labels=("pelvis_imu", "femur_r_imu"))
    back = write_ik_motion(tmp_path / "ik.mot", run)
    t_back, cols_back, back_in_degrees = oracle.opensim_read_motion(back, models[variant])
    assert back_in_degrees
    np.testing.assert_allclose(t_back, t, atol=1e-12)
    for c in (*PELVIS_COORDINATES, *COLUMNS):
        want = cols[c] * (sign if c == "knee_angle_r" else 1)
        np.testing.assert_allclose(cols_back[c], want, atol=1e-9, rtol=0, err_msg=c)

    got = oracle.body_transforms(models[variant], poses)
    for k, bodies in enumerate(got):
        rel, _ = our_femur(leg, ref.q[k])
        np.testing.assert_allclose(
            rel, bodies["pelvis"][:3, :3].T @ bodies["femur_r"][:3, :3], atol=1e-9)


# -- IMUs: a standing trial on Rajagopal2015 through our calibration and IK ------------------


def _trial(oracle, model: str, tmp_path, noise_deg: float, seconds: float = 4.0,
           rate: float = 50.0, knee_deg: tuple[float, float] = (2.0, 20.0)):
    """(truth columns, motion table, static table) of the standing hip-circle trial of
    ``opensim_oracle.hip_circles`` seen by four IMUs on OpenSim's bodies (random
    mountings, the data world turned 70 deg), the static trial 10 rows at all
    coordinates 0; both written with ``write_orientations`` and read back."""
    rng = np.random.default_rng(29)
    mountings = oracle.random_mountings(rng)
    t, truth = oracle.hip_circles(seconds, rate, knee_deg)
    poses = [{c: float(v[k]) for c, v in truth.items()} for k in range(t.size)]
    zero = {c: 0.0 for c in truth}
    kw = {"noise_deg": noise_deg, "rng": rng, "world_heading": 70 * DEG}
    quats = oracle.imu_quaternions(model, poses, mountings, **kw)
    static = oracle.imu_quaternions(model, [zero] * 10, mountings, **kw)
    labels = [f"{b}_imu" for b in mountings]
    motion = read_orientations(write_orientations(tmp_path / "motion.sto", t, labels, quats,
                                                  data_rate=rate))
    cal = read_orientations(write_orientations(tmp_path / "static.sto", np.arange(10) / 100.0,
                                               labels, static, data_rate=100.0))
    return truth, motion, cal


def _columns(table: OrientationTable, n: int) -> OrientationTable:
    """The first n IMU columns of a table (pelvis, femur, tibia, calcaneus)."""
    return OrientationTable(table.path, table.time, table.labels[:n], table.quaternions[:, :n],
                            table.data_rate, table.lines, table.header)


def _rms_deg(limb, motion, cal, truth, n: int, weights=None) -> dict[str, float]:
    run = ik_from_files(limb, _columns(motion, n), _columns(cal, n), pose=np.zeros(5),
                        posture="standing", weights=weights)
    ours = ik_motion_columns(run)
    return {c: float(np.degrees(np.sqrt(np.mean((ours[c] - truth[c]) ** 2)))) for c in ours}


def test_a_standing_imu_trial_on_rajagopal2015_gives_its_hip_angles(oracle, models, leg,
                                                                   tmp_path):
    """Hip circles standing (flexion -22..40, adduction -35..15, rotation +-28 deg, the
    knee nearly straight, 2..20 deg), noise-free, 4 s at 50 Hz, calibrated standing. RMS
    error against OpenSim's coordinates, deg (measured):

    * pelvis and femur IMUs only: pelvis and hip < 0.05 (measured < 1e-4): the hip is
      the same rotation in both models, whatever the angles combine to;
    * all four IMUs: every column within 3 (hip 0.4 flexion, 1.3 adduction, 2.3
      rotation; knee 0.2, ankle 0.3). What is left is the knee's difference, not the
      hip's convention: Rajagopal2015's walker knee turns the tibia about its long axis
      as it flexes (screw home), which our 1-DoF knee cannot, and the fit gives part of
      the tibia IMU's axial turn to hip rotation (the paper's hip order was 17.9 deg RMS
      off in rotation on a real trial of this kind)."""
    truth, motion, cal = _trial(oracle, models["rajagopal2015"], tmp_path, 0.0)
    two = _rms_deg(leg, motion, cal, truth, 2)
    four = _rms_deg(leg, motion, cal, truth, 4)
    for name, rms in (("pelvis+femur", two), ("four", four)):
        print(name, {c: round(v, 4) for c, v in rms.items()})
    assert max(two[c] for c in (*PELVIS_COORDINATES, *HIP)) < 0.05, two
    assert max(four[c] for c in COLUMNS) < 3.0, four
    assert four["knee_angle_r"] < 0.6 and four["ankle_angle_r"] < 0.6, four


def test_a_bent_knee_moves_the_fitted_hip_by_the_knee_models_difference(oracle, models, leg,
                                                                       tmp_path):
    """The same hip circles with the knee bending 5..95 deg (as far as in walking),
    noise-free. Rajagopal2015's tibia is 11 deg from a hinge's orientation at 90 deg
    (screw home, up to 2 deg of varus, a flexion axis 4 deg off the femur's Z); the fit
    spreads the tibia and foot IMUs' mismatch over every joint that turns them, and
    standing with the knee bent hip adduction turns the shank about its own axis. RMS
    error, deg (measured): all four IMUs: hip 1.7 flexion, 5.5 adduction, 2.4 rotation
    (bounds 2.2, 6.5, 3.2), knee 0.3, ankle 0.2; the tibia and calcaneus IMUs at weight
    0.01: the hip within 0.25 again (0.16), the knee and ankle as before."""
    truth, motion, cal = _trial(oracle, models["rajagopal2015"], tmp_path, 0.0,
                                knee_deg=(5.0, 95.0))
    four = _rms_deg(leg, motion, cal, truth, 4)
    light = _rms_deg(leg, motion, cal, truth, 4, {"tibia_r_imu": 0.01, "calcn_r_imu": 0.01})
    for name, rms in (("four", four), ("light shank/foot", light)):
        print(name, {c: round(v, 4) for c, v in rms.items()})
    assert four["knee_angle_r"] < 0.6 and four["ankle_angle_r"] < 0.6, four
    for c, bound in zip(HIP, (2.2, 6.5, 3.2), strict=True):
        assert four[c] < bound, four
    assert four["hip_adduction_r"] > 3.0, four  # the models' difference shows
    assert max(light[c] for c in HIP) < 0.25, light
    assert light["knee_angle_r"] < 0.6 and light["ankle_angle_r"] < 0.6, light


def test_a_noisy_standing_imu_trial_on_rajagopal2015(oracle, models, leg, tmp_path):
    """The standing hip circles of the first test with 2 deg RMS orientation noise (the
    calibration rows too): every column within 3 deg RMS of OpenSim's coordinates with
    all four IMUs, and the pelvis and hip with the pelvis and femur IMUs only."""
    truth, motion, cal = _trial(oracle, models["rajagopal2015"], tmp_path, 2.0)
    two = _rms_deg(leg, motion, cal, truth, 2)
    four = _rms_deg(leg, motion, cal, truth, 4)
    print("pelvis+femur", {c: round(v, 3) for c, v in two.items()})
    print("four", {c: round(v, 3) for c, v in four.items()})
    assert max(two[c] for c in (*PELVIS_COORDINATES, *HIP)) < 3.0, two
    assert max(four[c] for c in COLUMNS) < 3.0, four


# -- the benchmark that reports these numbers at length -------------------------------------


@pytest.mark.slow  # a benchmark smoke test (the project's marker for them)
def test_the_agreement_benchmark_runs_in_quick_mode(oracle, tmp_path):
    """``benchmarks/opensim_agreement.py --quick`` (2 s trials; about 10 s): its tables are
    filled, OpenSim's IK on its own model recovers the noise-free truth (< 0.1 deg RMS) and
    ours with the pelvis and femur IMUs (< 0.05 deg); the knee sweep shows the walker
    knee's coupled rotation (> 10 deg at 120 deg)."""
    from helpers import run_quick

    res = run_quick("opensim_agreement", tmp_path)
    (run,) = res["runs"].values()
    exact = run["standing"]["noise_0_deg"]
    for c in COLUMNS:
        assert exact["columns"][c]["opensim_vs_truth"]["rms_deg"] < 0.1, c
    for c in (*PELVIS_COORDINATES, *HIP):
        assert exact["emsmpc_pelvis_femur_only_vs_truth"][c]["rms_deg"] < 0.05, c
    noisy = run["standing"]["noise_2_deg"]["columns"]
    assert set(noisy) == set(COLUMNS) and set(run["seated"]["columns"]) == set(COLUMNS)
    assert run["model_differences"]["knee"][-1]["knee_deg"] == 120.0
    assert run["model_differences"]["knee"][-1]["tibia_orientation_deg"] > 10.0
    assert (tmp_path / "opensim_agreement_quick.md").read_text().count("| hip_flexion_r |") == 5
