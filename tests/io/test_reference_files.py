"""Sampled references and the files they come from: our CSV and OpenSim .mot/.sto.

The example files in examples/exercises/ are written by the generators below
(``write_knee_extension_csv``, ``write_seated_leg_mot``); a test checks they still match.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from emsmpc.errors import ConfigError
from emsmpc.io.opensim import (
    KNEE_SIGN_GAIT2392,
    OPENSIM_COORDINATES,
    load_opensim_reference,
    load_reference,
    read_storage,
)
from emsmpc.io.reference_files import load_csv_reference
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp.references import SampledReference, sampled_reference_deg

ROOT = Path(__file__).resolve().parents[2]
EXERCISES = ROOT / "examples" / "exercises"
KNEE_CSV = EXERCISES / "knee_extension.csv"
SEATED_MOT = EXERCISES / "seated_leg.mot"


# -- generators of the example files -------------------------------------------------------


def _min_jerk(t: np.ndarray, via: list[tuple[float, tuple[float, ...]]]) -> np.ndarray:
    """(K, n) deg: minimum-jerk moves between via-poses (time s, pose deg), held between."""
    times = [v[0] for v in via]
    poses = np.array([v[1] for v in via], dtype=float)
    out = np.empty((t.size, poses.shape[1]))
    for k, tk in enumerate(t):
        i = int(np.searchsorted(times, tk, side="right")) - 1
        if i >= len(times) - 1:
            out[k] = poses[-1]
            continue
        a, b = times[i], times[i + 1]
        tau = (tk - a) / (b - a)
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        out[k] = poses[i] + s * (poses[i + 1] - poses[i])
    return out


def knee_extension_csv_text() -> str:
    """K1-compatible: knee 90 -> 40 -> 90 deg over 6 s, 20 Hz."""
    t = np.round(np.arange(121) * EXAMPLE_DT, 10)
    via = [(0.0, (90.0,)), (0.5, (90.0,)), (2.5, (40.0,)), (3.5, (40.0,)), (5.5, (90.0,)),
           (6.0, (90.0,))]
    q = _min_jerk(t, via)
    lines = [
        "# Seated knee extension (K1): knee 90 -> 40 -> 90 deg; minimum-jerk moves of 2 s,",
        "# holds of 0.5 s, 1 s and 0.5 s. Our conventions: knee_flexion + flexion, 0 straight.",
        "# Written by tests/io/test_reference_files.py (knee_extension_csv_text).",
        "time_s,knee_flexion_deg",
    ]
    lines += [f"{tk:.2f},{qk:.6f}" for tk, qk in zip(t, q[:, 0], strict=True)]
    return "\n".join(lines) + "\n"


#: Our poses (hip flexion, abduction, rotation, knee, ankle) deg of the seated .mot
#: example (time s, pose): three movements, each from and back to the seated pose, one at a
#: time. Hip flexion stays at 90 deg throughout (below 90 the knee goes down into the seat;
#: above it the hip flexors must lift the whole leg), and the ankle dorsiflexes only with
#: the knee flexed (with a near-straight knee the stretched calf does not let it).
SEATED_VIA_DEG: list[tuple[float, tuple[float, ...]]] = [
    (0.0, (90.0, 0.0, 0.0, 90.0, 0.0)),  # seated, at rest
    (0.5, (90.0, 0.0, 0.0, 90.0, 0.0)),
    (2.5, (90.0, 0.0, 0.0, 40.0, -15.0)),  # knee extension, toes pointed (plantarflexion)
    (3.5, (90.0, 0.0, 0.0, 40.0, -15.0)),
    (5.5, (90.0, 0.0, 0.0, 90.0, 0.0)),
    (6.0, (90.0, 0.0, 0.0, 90.0, 0.0)),
    (7.5, (90.0, 0.0, -10.0, 90.0, 10.0)),  # external rotation, toes pulled up (knee bent)
    (8.0, (90.0, 0.0, -10.0, 90.0, 10.0)),
    (9.5, (90.0, 0.0, 0.0, 90.0, 0.0)),
    (10.0, (90.0, 0.0, 0.0, 90.0, 0.0)),
    (11.5, (90.0, 15.0, 0.0, 90.0, 0.0)),  # abduction: the knee moves out along the seat
    (12.0, (90.0, 15.0, 0.0, 90.0, 0.0)),
    (13.5, (90.0, 0.0, 0.0, 90.0, 0.0)),
    (14.0, (90.0, 0.0, 0.0, 90.0, 0.0)),
]
#: s, the sample interval of the example files (20 Hz).
EXAMPLE_DT = 0.05


def seated_leg_mot_text() -> str:
    """OpenSim-style motion (Rajagopal2015 coordinates and knee sign, degrees), right leg,
    20 Hz, 14 s; the header as OpenSim 4's inverse kinematics writes it."""
    end = SEATED_VIA_DEG[-1][0]
    t = np.round(np.arange(round(end / EXAMPLE_DT) + 1) * EXAMPLE_DT, 10)
    ours = _min_jerk(t, SEATED_VIA_DEG)
    flex, abd, rot, knee, ankle = ours.T
    # OpenSim columns from our angles: hip_adduction = -hip_abduction, the rest +1.
    cols = {
        "pelvis_tilt": np.zeros_like(t),  # not ours: ignored
        "hip_flexion_r": flex,
        "hip_adduction_r": -abd + 0.0,  # + 0.0: no "-0.000000"
        "hip_rotation_r": rot,
        "knee_angle_r": knee,
        "knee_angle_r_beta": knee,  # Rajagopal2015's patella coordinate: ignored
        "ankle_angle_r": ankle,
        "subtalar_angle_r": np.zeros_like(t),  # ignored
    }
    lines = [
        "seated_leg",
        "version=1",
        f"nRows={t.size}",
        f"nColumns={len(cols) + 1}",
        "inDegrees=yes",
        "",
        "Units are S.I. units (second, meters, Newtons, ...)",
        "If the header above contains a line with 'inDegrees', this indicates whether "
        "rotational values are in degrees (yes) or radians (no).",
        "",
        "Seated exercise for emsmpc problem L5 (examples/README.md); written by "
        "tests/io/test_reference_files.py (seated_leg_mot_text).",
        "endheader",
        "\t".join(["time", *cols]),
    ]
    for k, tk in enumerate(t):
        lines.append("\t".join([f"{tk:.2f}", *(f"{v[k]:.6f}" for v in cols.values())]))
    return "\n".join(lines) + "\n"


def test_example_files_are_what_their_generators_write():
    assert KNEE_CSV.read_text() == knee_extension_csv_text()
    assert SEATED_MOT.read_text() == seated_leg_mot_text()


# -- helpers -------------------------------------------------------------------------------


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _mot(columns: dict[str, np.ndarray], t: np.ndarray, *, header: str = "inDegrees=yes",
         version: str | None = "version=1") -> str:
    head = ["test", *([version] if version else []), f"nRows={t.size}",
            f"nColumns={len(columns) + 1}", *([header] if header else []), "endheader"]
    rows = ["\t".join(["time", *columns])]
    rows += ["\t".join([repr(float(tk)), *(repr(float(v[k])) for v in columns.values())])
             for k, tk in enumerate(t)]
    return "\n".join(head + rows) + "\n"


def _csv(columns: dict[str, np.ndarray], t: np.ndarray, time_name: str = "time") -> str:
    rows = [",".join([time_name, *columns])]
    rows += [",".join([repr(float(tk)), *(repr(float(v[k])) for v in columns.values())])
             for k, tk in enumerate(t)]
    return "\n".join(rows) + "\n"


def _time_in(message: str) -> float:
    found = re.search(r"t = (-?[0-9.]+) s", message)
    assert found, message
    return float(found.group(1))


@pytest.fixture
def motion():
    """A smooth 3 s knee-and-hip motion, 50 Hz: t (K,), q (K, 2) deg."""
    t = np.linspace(0.0, 3.0, 151)
    knee = 60.0 + 30.0 * np.cos(2 * np.pi * t / 3.0)
    hip = 80.0 + 10.0 * np.sin(2 * np.pi * t / 3.0) ** 2
    return t, np.column_stack([knee, hip])


# -- units: degrees and radians files give the same reference ------------------------------


def test_csv_in_degrees_and_radians_load_to_the_same_reference(tmp_path, motion):
    t, q_deg = motion
    deg = _write(tmp_path / "deg.csv", _csv(
        {"knee_flexion_deg": q_deg[:, 0], "hip_flexion_deg": q_deg[:, 1]}, t))
    rad = _write(tmp_path / "rad.csv", _csv(
        {"hip_flexion_rad": np.radians(q_deg[:, 1]), "knee_flexion_rad": np.radians(q_deg[:, 0])},
        t, time_name="time_s"))
    joints = ("knee_flexion", "hip_flexion")
    a, b = load_reference(deg, joints), load_reference(rad, joints)
    assert a.joint_names == b.joint_names == joints
    grid = np.linspace(-0.5, 3.5, 1001)
    for x, y in zip(a(grid), b(grid), strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.q, np.radians(q_deg), rtol=0, atol=1e-12)


def test_mot_in_degrees_and_sto_in_radians_load_to_the_same_reference(tmp_path, motion):
    t, q_deg = motion
    cols = {"knee_angle_r": q_deg[:, 0], "hip_flexion_r": q_deg[:, 1]}
    mot = _write(tmp_path / "m.mot", _mot(cols, t, header="inDegrees=yes"))
    sto = _write(tmp_path / "m.sto", _mot({k: np.radians(v) for k, v in cols.items()}, t,
                                          header="inDegrees=no"))
    joints = ("hip_flexion", "knee_flexion")
    a, b = load_reference(mot, joints), load_reference(sto, joints)
    grid = np.linspace(0.0, 3.0, 777)
    for x, y in zip(a(grid), b(grid), strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.q, np.radians(q_deg[:, ::-1]), rtol=0, atol=1e-12)


def test_units_when_in_degrees_is_absent_follow_opensim(tmp_path):
    t = np.array([0.0, 1.0])
    cols = {"knee_angle_r": np.array([1.0, 1.0])}
    # version >= 1 without inDegrees: radians (OpenSim's default inDegrees=no)
    sto = _write(tmp_path / "a.sto", _mot(cols, t, header=""))
    assert not read_storage(sto).in_degrees
    np.testing.assert_allclose(load_reference(sto, ["knee_flexion"]).q, 1.0)
    # old (no version line) .mot: degrees, as SIMM motion files
    old = _write(tmp_path / "b.mot", _mot(cols, t, header="", version=None))
    assert read_storage(old).in_degrees
    np.testing.assert_allclose(load_reference(old, ["knee_flexion"]).q, math.radians(1.0))
    # the old "Angles are in ..." line decides
    said = _write(tmp_path / "c.mot", _mot(cols, t, header="Angles are in radians.",
                                           version=None))
    assert not read_storage(said).in_degrees
    # an explicit inDegrees wins
    explicit = _write(tmp_path / "d.mot", _mot(cols, t, header="inDegrees=no", version=None))
    assert not read_storage(explicit).in_degrees


def test_in_degrees_must_be_yes_or_no(tmp_path):
    path = _write(tmp_path / "x.mot", _mot({"knee_angle_r": np.ones(2)}, np.arange(2.0),
                                           header="inDegrees=maybe"))
    with pytest.raises(ConfigError, match=r"x\.mot line \d+: inDegrees must be yes or no, "
                                          r"got 'maybe'"):
        load_reference(path, ["knee_flexion"])


# -- OpenSim sign mapping ------------------------------------------------------------------


def _one_row_mot(tmp_path: Path, values: dict[str, float], name: str = "s.mot") -> Path:
    t = np.array([0.0, 1.0])
    return _write(tmp_path / name, _mot({k: np.full(2, v) for k, v in values.items()}, t))


def test_opensim_signs_map_to_our_conventions(tmp_path):
    path = _one_row_mot(tmp_path, {
        "hip_rotation_r": 5.0,  # + internal in both
        "hip_adduction_r": 10.0,  # OpenSim + adduction -> our abduction -10
        "hip_flexion_r": 30.0,
        "knee_angle_r": 60.0,  # Rajagopal2015: + flexion
        "ankle_angle_r": -10.0,  # plantarflexion in both
    })
    ref = load_reference(path, JOINT_NAMES)
    q_deg, qd, qdd = ref(0.5)
    np.testing.assert_allclose(np.degrees(q_deg), [30.0, -10.0, 5.0, 60.0, -10.0], atol=1e-12)
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-12)


def test_mapping_table_is_written_once_with_the_documented_signs():
    table = {m.joint: (m.coordinate, m.sign) for m in OPENSIM_COORDINATES}
    assert table == {
        "hip_rotation": ("hip_rotation", 1),
        "hip_abduction": ("hip_adduction", -1),
        "hip_flexion": ("hip_flexion", 1),
        "knee_flexion": ("knee_angle", 1),
        "ankle_dorsiflexion": ("ankle_angle", 1),
    }
    assert set(table) == set(JOINT_NAMES)


def test_gait2392_knee_sign(tmp_path):
    path = _one_row_mot(tmp_path, {"knee_angle_r": -60.0})  # gait2392: flexion negative
    ref = load_reference(path, ["knee_flexion"], knee_sign=KNEE_SIGN_GAIT2392)
    np.testing.assert_allclose(np.degrees(ref.q), 60.0, atol=1e-12)


def test_a_wrong_knee_sign_is_caught_as_impossible_hyperextension(tmp_path):
    path = _one_row_mot(tmp_path, {"knee_angle_r": -60.0}, name="g2392.mot")
    with pytest.raises(ConfigError) as err:
        load_reference(path, ["knee_flexion"])
    msg = str(err.value)
    assert "g2392.mot" in msg and "knee_angle_r" in msg and "-60.00 deg" in msg
    assert "t = 0 s" in msg and "knee_sign=-1" in msg


def test_knee_sign_must_be_plus_or_minus_one(tmp_path):
    path = _one_row_mot(tmp_path, {"knee_angle_r": 60.0})
    with pytest.raises(ConfigError, match="knee_sign must be"):
        load_reference(path, ["knee_flexion"], knee_sign=2)


def test_left_side_reads_the_l_columns_with_the_same_signs(tmp_path):
    path = _one_row_mot(tmp_path, {
        "hip_adduction_r": 10.0, "knee_angle_r": 20.0,
        "hip_adduction_l": -5.0, "knee_angle_l": 70.0,
    })
    left = load_reference(path, ["hip_abduction", "knee_flexion"], side="l")
    np.testing.assert_allclose(np.degrees(left.q[0]), [5.0, 70.0], atol=1e-12)
    right = load_reference(path, ["hip_abduction", "knee_flexion"])
    np.testing.assert_allclose(np.degrees(right.q[0]), [-10.0, 20.0], atol=1e-12)
    with pytest.raises(ConfigError, match=r"side must be one of \['r', 'l'\], got 'x'"):
        load_reference(path, ["knee_flexion"], side="x")


def test_opensim4_state_columns_are_read_by_coordinate(tmp_path):
    t = np.array([0.0, 1.0])
    path = _write(tmp_path / "states.sto", _mot({
        "/jointset/walker_knee_r/knee_angle_r/value": np.full(2, 1.0),
        "/jointset/walker_knee_r/knee_angle_r/speed": np.full(2, 9.0),
    }, t, header="inDegrees=no"))
    np.testing.assert_allclose(load_reference(path, ["knee_flexion"]).q, 1.0)


# -- the spline ----------------------------------------------------------------------------


def test_spline_reproduces_the_samples_and_its_derivatives_match_finite_differences(motion):
    t, q_deg = motion
    ref = sampled_reference_deg(("knee_flexion", "hip_flexion"), t, q_deg)
    q, _, _ = ref(t)
    np.testing.assert_allclose(q, np.radians(q_deg), rtol=0, atol=1e-12)
    grid = np.linspace(0.05, 2.95, 97) + 0.0037  # off the knots (qddd jumps there)
    h = 1e-5
    q_p, qd_p, _ = ref(grid + h)
    q_m, qd_m, _ = ref(grid - h)
    _, qd, qdd = ref(grid)
    np.testing.assert_allclose(qd, (q_p - q_m) / (2 * h), rtol=0, atol=1e-7)
    np.testing.assert_allclose(qdd, (qd_p - qd_m) / (2 * h), rtol=0, atol=1e-6)


def test_smooth_function_at_100_hz_is_interpolated_within_1e_6_rad():
    """A motion at rest at both ends (what a clamped spline assumes), and a sine wave
    through full periods repeated (periodic spline): error < 1e-6 rad between samples."""
    T = 4.0
    t = np.linspace(0.0, T, 401)  # 100 Hz
    mid = 0.5 * (t[:-1] + t[1:])
    rest = lambda x: 0.6 * (1 - np.cos(2 * np.pi * x / T))  # noqa: E731
    ref = SampledReference(("knee_flexion",), t, rest(t))
    assert np.max(np.abs(ref(mid)[0][:, 0] - rest(mid))) < 1e-6
    wave = lambda x: 0.4 * np.sin(2 * np.pi * x / 2.0) + 0.1 * np.sin(2 * np.pi * x)  # noqa: E731
    periodic = SampledReference(("knee_flexion",), t, wave(t), repeat=True)
    assert np.max(np.abs(periodic(mid)[0][:, 0] - wave(mid))) < 1e-6
    # ... also past the samples, wrapping
    later = mid + 3 * T
    assert np.max(np.abs(periodic(later)[0][:, 0] - wave(later))) < 1e-6
    # a clamped spline bends a moving end to rest; away from the ends it is as accurate
    clamped = SampledReference(("knee_flexion",), t, wave(t))
    inner = mid[(mid > 0.2) & (mid < T - 0.2)]
    assert np.max(np.abs(clamped(inner)[0][:, 0] - wave(inner))) < 1e-6


def test_outside_the_samples_the_end_poses_are_held_at_rest(motion):
    t, q_deg = motion
    ref = sampled_reference_deg(("knee_flexion", "hip_flexion"), t, q_deg)
    for when, k in ((-2.0, 0), (-1e-9, 0), (3.0 + 1e-9, -1), (10.0, -1)):
        q, qd, qdd = ref(when)
        assert q.shape == qd.shape == qdd.shape == (2,)
        np.testing.assert_allclose(q, np.radians(q_deg[k]), atol=1e-12)
        np.testing.assert_array_equal(qd, 0.0)
        np.testing.assert_array_equal(qdd, 0.0)
    # clamped: the velocity is continuous where the holds start
    _, qd_ends, _ = ref(np.array([0.0, 3.0]))
    np.testing.assert_allclose(qd_ends, 0.0, atol=1e-12)


def test_repeated_reference_wraps_with_continuous_velocity(motion):
    t, q_deg = motion
    ref = sampled_reference_deg(("knee_flexion", "hip_flexion"), t, q_deg, repeat=True)
    assert ref.period == pytest.approx(3.0)
    a = ref(np.array([0.7, 2.999999, 3.0, 3.000001]))
    b = ref(np.array([0.7 + 3 * ref.period, -1e-6, 0.0, 1e-6]))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-6)
    assert ref.covers(1e6)


def test_repeat_needs_the_last_sample_at_the_first():
    t = np.array([0.0, 1.0, 2.0])
    with pytest.raises(ConfigError) as err:
        SampledReference(("knee_flexion",), t, np.array([1.0, 1.2, 1.0 + 1e-6]), repeat=True)
    msg = str(err.value)
    assert "must end at its start pose" in msg and "knee_flexion" in msg and "t = 2 s" in msg
    ok = SampledReference(("knee_flexion",), t, np.array([1.0, 1.2, 1.0 + 1e-10]), repeat=True)
    assert ok.q[-1, 0] == ok.q[0, 0]


def test_call_shapes_and_the_sample_grid(motion):
    t, q_deg = motion
    ref = sampled_reference_deg(("knee_flexion", "hip_flexion"), t, q_deg)
    arrays = ref([0.1, 0.2, 0.3])
    assert all(a.shape == (3, 2) for a in arrays)
    grid = ref.sample(0.1, 0.1, 3)
    for x, y in zip(arrays, grid, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-15)
    with pytest.raises(ConfigError, match="finite"):
        ref(float("nan"))


def test_samples_are_read_only(motion):
    t, q_deg = motion
    ref = sampled_reference_deg(("knee_flexion", "hip_flexion"), t, q_deg)
    with pytest.raises(ValueError):
        ref.q[0, 0] = 1.0


# -- validation of the samples -------------------------------------------------------------


def test_fewer_than_two_samples():
    with pytest.raises(ConfigError, match="at least 2 samples, got 1"):
        SampledReference(("knee_flexion",), np.array([0.0]), np.array([1.0]))


def test_non_increasing_time_names_the_index():
    with pytest.raises(ConfigError, match=r"strictly increasing: t\[2\] = 1 s is not after "
                                          r"t\[1\] = 1 s"):
        SampledReference(("knee_flexion",), np.array([0.0, 1.0, 1.0]), np.zeros(3))


def test_non_increasing_time_in_a_file_names_file_line_and_sample(tmp_path):
    path = _write(tmp_path / "back.csv", "time,knee_flexion_deg\n0,90\n0.5,80\n0.4,70\n")
    with pytest.raises(ConfigError, match=r"time in file .*back\.csv must be strictly "
                                          r"increasing: 0\.4 s at line 4 \(sample 2\)"):
        load_reference(path, ["knee_flexion"])


def test_nan_sample_names_the_joint_and_the_time():
    q = np.zeros((4, 2))
    q[2, 1] = np.nan
    with pytest.raises(ConfigError, match=r"reference for hip_flexion is nan at t = 0\.3 s"):
        SampledReference(("knee_flexion", "hip_flexion"), np.array([0.1, 0.2, 0.3, 0.4]), q)


def test_nan_in_a_csv_names_column_joint_time_and_file(tmp_path):
    path = _write(tmp_path / "gap.csv",
                  "time,knee_flexion_deg,hip_flexion_deg\n0,90,80\n0.5,nan,80\n1,90,80\n")
    with pytest.raises(ConfigError) as err:
        load_reference(path, ["hip_flexion", "knee_flexion"])
    msg = str(err.value)
    assert "knee_flexion_deg" in msg and "gap.csv" in msg and "nan" in msg
    assert _time_in(msg) == 0.5 and "line 3" in msg


def test_nan_in_a_mot_names_column_joint_and_time(tmp_path):
    t = np.array([0.0, 0.25, 0.5])
    path = _write(tmp_path / "gap.mot", _mot({"knee_angle_r": np.array([90.0, np.nan, 80.0])},
                                             t))
    with pytest.raises(ConfigError) as err:
        load_reference(path, ["knee_flexion"])
    msg = str(err.value)
    assert "knee_angle_r (joint knee_flexion)" in msg and "gap.mot" in msg
    assert _time_in(msg) == 0.25


def test_nan_in_a_column_not_requested_is_ignored(tmp_path):
    path = _write(tmp_path / "x.csv",
                  "time,knee_flexion_deg,hip_flexion_deg\n0,90,nan\n1,80,nan\n")
    ref = load_reference(path, ["knee_flexion"])
    np.testing.assert_allclose(np.degrees(ref.q[:, 0]), [90.0, 80.0])


# -- range of motion and horizon -----------------------------------------------------------


def test_out_of_range_reference_names_the_first_sample_outside(tmp_path):
    t = np.linspace(0.0, 2.0, 21)
    knee = 60.0 + 50.0 * np.sin(np.pi * t / 2.0) ** 2  # peaks at 110 deg at t = 1 s
    path = _write(tmp_path / "deep.csv", _csv({"knee_flexion_deg": knee}, t))
    ref = load_reference(path, ["knee_flexion"])
    with pytest.raises(ConfigError) as err:
        ref.check_within([0.0], [math.radians(100.0)])
    msg = str(err.value)
    assert "knee_flexion" in msg and "deep.csv" in msg and "above" in msg
    assert "allowed 0.00 deg to 100.00 deg" in msg
    # the spline crosses 100 deg at 0.705 s; the first sample above it is t = 0.8 s
    assert _time_in(msg) == 0.8 and "(line 10, column knee_flexion_deg" in msg
    assert f": {float(knee[8])!r} deg," in msg and "first of 5 samples outside" in msg
    assert ref.check_within([0.0], [math.radians(110.0) + 1e-9]) is None


#: A knee motion at 20 Hz with one bad sample: 400 deg at t = 0.05 s.
BAD_KNEE_DEG = (90.0, 400.0, 90.0, 88.0, 85.0, 85.0)
BAD_KNEE_T = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25)


def test_csv_sample_outside_the_range_is_reported_at_the_files_sample(tmp_path):
    """A 400 deg sample: named at its own time, value, line and column, not where the
    spline towards it crosses the bound (about 0.01 s)."""
    from emsmpc.ocp import problems

    rows = "\n".join(f"{tk:.3f},{v:.6f}" for tk, v in zip(BAD_KNEE_T, BAD_KNEE_DEG,
                                                          strict=True))
    path = _write(tmp_path / "spike.csv",
                  "# one bad sample\ntime_s,knee_flexion_deg\n" + rows + "\n")
    ref = load_reference(path, ["knee_flexion"])
    with pytest.raises(ConfigError) as err:
        problems.k1(reference=ref)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg == (
        f"reference for knee_flexion (file {path}) is above its range of motion at "
        "t = 0.05 s (line 4, column knee_flexion_deg): 400 deg, allowed 0.00 deg to "
        "150.00 deg"
    )


def test_mot_sample_outside_the_range_is_reported_at_the_files_sample(tmp_path):
    from emsmpc.ocp import problems

    t = np.array(BAD_KNEE_T)
    path = _write(tmp_path / "spike.mot", _mot({"knee_angle_r": np.array(BAD_KNEE_DEG)}, t))
    ref = load_reference(path, ["knee_flexion"])
    with pytest.raises(ConfigError) as err:
        problems.k1(reference=ref)
    msg = str(err.value)
    lines = path.read_text().splitlines()
    line = next(i for i, ln in enumerate(lines, start=1) if ln.startswith("0.05\t"))
    assert msg == (
        f"reference for knee_flexion (file {path}) is above its range of motion at "
        f"t = 0.05 s (line {line}, column knee_angle_r): 400 deg, allowed 0.00 deg to "
        "150.00 deg"
    )


def test_a_sample_in_radians_or_of_the_other_sign_is_given_in_deg_and_as_written(tmp_path):
    t = np.array(BAD_KNEE_T)
    rad = np.radians(BAD_KNEE_DEG)
    sto = _write(tmp_path / "spike.sto", _mot({"knee_angle_r": rad}, t, header="inDegrees=no"))
    with pytest.raises(ConfigError) as err:
        load_reference(sto, ["knee_flexion"]).check_within([0.0], [math.radians(150.0)])
    msg = str(err.value)
    assert _time_in(msg) == 0.05 and f"400 deg ({float(rad[1])!r} rad as written)" in msg
    csv_rad = _write(tmp_path / "spike.csv", _csv({"knee_flexion_rad": rad}, t))
    with pytest.raises(ConfigError) as err:
        load_reference(csv_rad, ["knee_flexion"]).check_within([0.0], [math.radians(150.0)])
    assert "column knee_flexion_rad" in str(err.value)
    assert f"400 deg ({float(rad[1])!r} rad as written)" in str(err.value)
    # OpenSim's hip_adduction is minus our abduction: -50 in the file is abduction 50 deg
    add = np.array([0.0, 0.0, -50.0, 0.0])
    mot = _write(tmp_path / "abd.mot", _mot({"hip_adduction_r": add}, np.arange(4) * 0.5))
    with pytest.raises(ConfigError) as err:
        load_reference(mot, ["hip_abduction"]).check_within(
            [math.radians(-20.0)], [math.radians(40.0)])
    msg = str(err.value)
    assert "reference for hip_abduction" in msg and "above" in msg and "t = 1 s" in msg
    assert "column hip_adduction_r): 50 deg (-50 deg as written), allowed -20.00 deg to " \
           "40.00 deg" in msg


def test_the_earliest_sample_outside_is_named_whichever_joint(tmp_path):
    t = np.round(np.arange(5) * 0.1, 10)  # written as 0.1, 0.2, ...
    path = _write(tmp_path / "two.csv", _csv({
        "knee_flexion_deg": np.array([90.0, 90.0, 90.0, 160.0, 90.0]),  # out at 0.3 s
        "hip_flexion_deg": np.array([90.0, 120.0, 90.0, 90.0, 90.0]),  # out at 0.1 s
    }, t))
    ref = load_reference(path, ["knee_flexion", "hip_flexion"])
    with pytest.raises(ConfigError) as err:
        ref.check_within(np.radians([0.0, -30.0]), np.radians([150.0, 100.0]))
    msg = str(err.value)
    assert "reference for hip_flexion" in msg and _time_in(msg) == 0.1
    assert "(line 3, column hip_flexion_deg): 120 deg" in msg
    # select keeps where each sample came from
    with pytest.raises(ConfigError) as err:
        ref.select(["knee_flexion"]).check_within([0.0], [math.radians(150.0)])
    assert "t = 0.3 s (line 5, column knee_flexion_deg): 160 deg" in str(err.value)


def test_spline_overshoot_between_samples_inside_is_still_caught(tmp_path):
    """Every sample within 100 deg, but the spline rises past it between the last two
    rising samples: named at the interpolated time, with the samples around it."""
    t = np.arange(7) * 0.1
    knee = np.array([60.0, 70.0, 80.0, 90.0, 100.0, 100.0, 100.0])
    path = _write(tmp_path / "over.csv", _csv({"knee_flexion_deg": knee}, t))
    ref = load_reference(path, ["knee_flexion"])
    with pytest.raises(ConfigError) as err:
        ref.check_within([0.0], [math.radians(100.0)])
    msg = str(err.value)
    assert "reference for knee_flexion" in msg and "over.csv" in msg and "above" in msg
    assert 0.4 < _time_in(msg) < 0.5
    assert "between the samples at t = 0.4 s (line 6) and t = 0.5 s (line 7)" in msg
    assert "allowed 0.00 deg to 100.00 deg" in msg
    peak = np.degrees(ref(np.linspace(0.4, 0.5, 1001))[0]).max()
    assert peak > 100.0
    assert ref.check_within([0.0], [math.radians(peak) + 1e-9]) is None


def test_reference_shorter_than_the_horizon_is_rejected(motion):
    t, q_deg = motion
    ref = sampled_reference_deg(("knee_flexion", "hip_flexion"), t, q_deg, source="file m.csv")
    dt, N = 0.02, 25
    ref.check_covers(2.0, 2.0 + N * dt)  # ends at 2.5 s <= 3 s
    assert ref.covers(3.0) and not ref.covers(3.01)
    with pytest.raises(ConfigError, match=r"reference for knee_flexion, hip_flexion \(file "
                                          r"m\.csv\) ends at 3 s, shorter than the horizon "
                                          r"needs \(3\.1 s"):
        ref.check_covers(2.6, 2.6 + N * dt)
    looped = sampled_reference_deg(("knee_flexion", "hip_flexion"), t,
                                   np.vstack([q_deg[:-1], q_deg[:1]]), repeat=True)
    looped.check_covers(2.6, 2.6 + N * dt)


# -- select --------------------------------------------------------------------------------


def test_select_reorders_and_names_missing_joints(motion):
    t, q_deg = motion
    ref = sampled_reference_deg(("knee_flexion", "hip_flexion"), t, q_deg)
    sub = ref.select(["hip_flexion", "knee_flexion"])
    assert sub.joint_names == ("hip_flexion", "knee_flexion")
    np.testing.assert_allclose(sub(1.234)[0], ref(1.234)[0][::-1], atol=1e-15)
    with pytest.raises(ConfigError, match=r"no joint\(s\) \['ankle_dorsiflexion'\]; it has "
                                          r"\['knee_flexion', 'hip_flexion'\]"):
        ref.select(["knee_flexion", "ankle_dorsiflexion"])


# -- file errors ---------------------------------------------------------------------------


def test_unknown_suffix(tmp_path):
    path = _write(tmp_path / "motion.txt", "time,knee_flexion_deg\n0,1\n1,1\n")
    with pytest.raises(ConfigError, match=r"motion\.txt has the suffix '\.txt'; reference files "
                                          r"must be one of \['\.csv', '\.mot', '\.sto'\]"):
        load_reference(path, ["knee_flexion"])


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_reference(tmp_path / "nope.csv", ["knee_flexion"])


def test_missing_csv_column_lists_what_the_file_has(tmp_path):
    path = _write(tmp_path / "k.csv", "time,knee_flexion_deg,hip_flexion\n0,90,80\n1,90,80\n")
    with pytest.raises(ConfigError) as err:
        load_reference(path, ["knee_flexion", "hip_flexion", "ankle_dorsiflexion"])
    msg = str(err.value)
    assert "['hip_flexion', 'ankle_dorsiflexion']" in msg and "k.csv" in msg
    assert "needs a unit suffix" in msg  # the bare hip_flexion column
    assert "['time', 'knee_flexion_deg', 'hip_flexion']" in msg


def test_missing_opensim_column_lists_what_the_file_has(tmp_path):
    path = _one_row_mot(tmp_path, {"knee_angle_r": 60.0})
    with pytest.raises(ConfigError) as err:
        load_reference(path, ["knee_flexion", "ankle_dorsiflexion"])
    msg = str(err.value)
    assert "['ankle_angle_r']" in msg and "ankle_dorsiflexion" in msg
    assert "['time', 'knee_angle_r']" in msg


def test_both_units_for_one_joint_is_an_error(tmp_path):
    path = _write(tmp_path / "two.csv",
                  "time,knee_flexion_deg,knee_flexion_rad\n0,90,1.5\n1,90,1.5\n")
    with pytest.raises(ConfigError, match=r"gives knee_flexion twice, as "
                                          r"\['knee_flexion_deg', 'knee_flexion_rad'\]"):
        load_reference(path, ["knee_flexion"])


def test_csv_needs_exactly_one_time_column(tmp_path):
    both = _write(tmp_path / "t2.csv", "time,time_s,knee_flexion_deg\n0,0,90\n1,1,90\n")
    with pytest.raises(ConfigError, match="exactly one time column"):
        load_reference(both, ["knee_flexion"])
    none = _write(tmp_path / "t0.csv", "t,knee_flexion_deg\n0,90\n1,90\n")
    with pytest.raises(ConfigError, match=r"found none; its columns: \['t', 'knee_flexion_deg'\]"):
        load_reference(none, ["knee_flexion"])


def test_csv_cell_that_is_not_a_number(tmp_path):
    path = _write(tmp_path / "bad.csv", "time,knee_flexion_deg\n0,90\n1,ninety\n")
    with pytest.raises(ConfigError, match=r"bad\.csv line 3, column knee_flexion_deg: "
                                          r"'ninety' is not a number"):
        load_reference(path, ["knee_flexion"])


def test_mot_without_endheader_or_time_or_with_a_wrong_row_count(tmp_path):
    no_end = _write(tmp_path / "a.mot", "name\ninDegrees=yes\ntime\tknee_angle_r\n0\t1\n")
    with pytest.raises(ConfigError, match="no 'endheader' line"):
        load_reference(no_end, ["knee_flexion"])
    no_time = _write(tmp_path / "b.mot", "b\ninDegrees=yes\nendheader\nt\tknee_angle_r\n"
                                         "0\t1\n1\t1\n")
    with pytest.raises(ConfigError, match=r"no 'time' column; its columns: \['t', "
                                          r"'knee_angle_r'\]"):
        load_reference(no_time, ["knee_flexion"])
    short = _write(tmp_path / "c.mot", "c\nnRows=3\ninDegrees=yes\nendheader\n"
                                       "time\tknee_angle_r\n0\t1\n1\t1\n")
    with pytest.raises(ConfigError, match="header says nRows=3 but the table has 2 rows"):
        load_reference(short, ["knee_flexion"])


def test_side_and_knee_sign_do_not_apply_to_csv(tmp_path):
    path = _write(tmp_path / "k.csv", "time,knee_flexion_deg\n0,90\n1,90\n")
    with pytest.raises(ConfigError, match="OpenSim files only"):
        load_reference(path, ["knee_flexion"], side="l")


def test_readers_can_be_called_directly(tmp_path):
    csv_path = _write(tmp_path / "k.csv", "time,knee_flexion_deg\n0,90\n1,80\n")
    mot_path = _one_row_mot(tmp_path, {"knee_angle_r": 60.0})
    assert load_csv_reference(csv_path, ["knee_flexion"]).joint_names == ("knee_flexion",)
    assert load_opensim_reference(mot_path, "knee_flexion").joint_names == ("knee_flexion",)


# -- the example files and the problem factories -------------------------------------------


def test_knee_extension_example_loads_and_k1_accepts_it():
    from emsmpc.ocp import problems

    ref = load_reference(KNEE_CSV, ("knee_flexion",), repeat=True)
    assert ref.end_time == pytest.approx(6.0)
    np.testing.assert_allclose(np.degrees(ref(0.0)[0]), [90.0], atol=1e-9)
    np.testing.assert_allclose(np.degrees(ref(3.0)[0]), [40.0], atol=1e-9)
    assert np.degrees(ref.q).min() == pytest.approx(40.0)
    k1 = problems.k1(reference=ref)
    assert k1.reference is ref
    ref.check_covers(0.0, 0.0 + k1.N * k1.dt)


def test_seated_mot_example_loads_and_l5_accepts_it():
    from emsmpc.ocp import problems

    ref = load_reference(SEATED_MOT, JOINT_NAMES)
    assert ref.joint_names == JOINT_NAMES
    assert ref.end_time == pytest.approx(SEATED_VIA_DEG[-1][0])
    # at every via-pose's time the pose is that via-pose, in our conventions
    for when, pose in SEATED_VIA_DEG:
        np.testing.assert_allclose(np.degrees(ref(when)[0]), pose, atol=1e-9)
    l5 = problems.l5(reference=ref)
    assert l5.reference is ref
    sub = ref.select(("knee_flexion",))
    np.testing.assert_allclose(np.degrees(sub(2.5)[0]), [40.0], atol=1e-9)
