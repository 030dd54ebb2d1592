"""What ``emsmpc model`` says each coordinate is, checked against the forward kinematics:
the coordinate table (ISB and the paper's hip order), the segment table's inertia axes,
the hip-coordinates figure, and the command's errors."""

from __future__ import annotations

import math
import struct
import sys

import numpy as np
import pytest

from emsmpc.cli import main
from emsmpc.errors import ConfigError
from emsmpc.io.model_report import (
    MOTION_POINTS,
    coordinate_motions,
    coordinate_table,
    direction_words,
    hip_order,
    segment_table,
)
from emsmpc.models import LowerLimb, Subject
from emsmpc.models.chain import paper_leg5_chain

SEATED = np.radians([90.0, 0.0, 0.0, 90.0, 0.0])
STANDING = np.zeros(5)
PAPER_SEATED = np.radians([0.0, 0.0, 90.0, 90.0, 0.0])  # (rotation, abduction, flexion, ...)
UP, LATERAL, ANTERIOR = np.eye(3)  # the {0} axes: x0 up the trunk, y0 lateral, z0 anterior
MM_PER_DEG = 1e3 * math.pi / 180.0
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def isb() -> LowerLimb:
    return LowerLimb(Subject(), posture="seated")


@pytest.fixture(scope="module")
def paper(isb) -> LowerLimb:
    s = isb.subject
    return LowerLimb(s, chain=paper_leg5_chain(s.segments(), s.hip_half_width_m))


def _rows(text: str) -> dict[str, dict[str, str]]:
    """The coordinate table parsed: joint -> column header -> cell (left-aligned columns,
    their extents read from the dashes under the header)."""
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("joint "))
    header, dashes = lines[k], lines[k + 1]
    spans, start = [], 0
    for part in dashes.split("  "):
        spans.append((start, start + len(part)))
        start += len(part) + 2
    names = [header[a:b].strip() for a, b in spans]
    out = {}
    for ln in lines[k + 2:]:
        if not ln or ln[0] == " " or "  " not in ln:
            break
        cells = [ln[a:b].strip() for a, b in spans]
        out[cells[0]] = dict(zip(names, cells, strict=True))
    return out


def _motion(leg: LowerLimb, q: np.ndarray, joint: str):
    return next(m for m in coordinate_motions(leg, q) if m.joint == joint)


def _mm_per_deg(rate: np.ndarray, axis: np.ndarray) -> float:
    return float(rate @ axis) * MM_PER_DEG


# ------------------------------------------------------------ the measured motion


def test_rates_are_the_jacobian_and_turn_about_the_printed_axis(isb, paper):
    """The measured columns are rigid-body motion about the axis they print: a point the
    joint carries moves at axis x (point - joint origin), one proximal to it stays, and
    both are the model's geometric Jacobian."""
    rng = np.random.default_rng(3)
    for leg in (isb, paper):
        q = leg.q_min + rng.uniform(0.2, 0.8, leg.n) * (leg.q_max - leg.q_min)
        poses = leg.forward_kinematics(q)
        for i, m in enumerate(coordinate_motions(leg, q)):
            assert np.linalg.norm(m.axis) == pytest.approx(1.0)
            origin = np.array(poses[i], dtype=float)[:3, 3]
            for point in MOTION_POINTS:
                p = np.array(leg.point_position(point)(q), dtype=float).ravel()
                J = np.array(leg.jacobian(point)(q), dtype=float)
                distal = leg.chain.frame_index(point) > i  # carried by joint i + 1
                expected = np.cross(m.axis, p - origin) if distal else np.zeros(3)
                np.testing.assert_allclose(m.rates[point], expected, atol=1e-8)
                np.testing.assert_allclose(m.rates[point], J[:3, i], atol=1e-8)


@pytest.mark.parametrize("q", [SEATED, STANDING], ids=["seated", "standing"])
def test_abduction_moves_the_knee_laterally_seated_and_standing(isb, q):
    l1 = isb.segments["thigh"].length
    m = _motion(isb, q, "hip_abduction")
    np.testing.assert_allclose(m.rates["knee"], l1 * LATERAL, atol=1e-6)  # m/rad, lateral only
    row = _rows(coordinate_table(isb, q))["hip_abduction"]
    assert row["knee moves"] == f"{l1 * MM_PER_DEG:.1f} lateral"
    assert row["+ means"] == "+ moves the knee laterally (abduction)"


def test_abduction_turns_about_the_thighs_antero_posterior_axis_in_every_posture(isb):
    """The axis is perpendicular to the thigh and to the flexion axis, so it is the
    thigh's antero-posterior axis after flexion: vertical seated, posterior standing, and
    carried by flexion in between."""
    for flexion_deg in (-30.0, 0.0, 45.0, 90.0):
        q = np.radians([flexion_deg, 0.0, 0.0, 0.0, 0.0])
        hip = np.array(isb.point_position("hip")(q), dtype=float).ravel()
        knee = np.array(isb.point_position("knee")(q), dtype=float).ravel()
        axis = _motion(isb, q, "hip_abduction").axis
        assert axis @ (knee - hip) == pytest.approx(0.0, abs=1e-9)
        assert axis @ LATERAL == pytest.approx(0.0, abs=1e-9)
        f = math.radians(flexion_deg)  # the posterior axis turned by flexion about y0
        np.testing.assert_allclose(axis, -(math.cos(f) * ANTERIOR + math.sin(f) * UP),
                                   atol=1e-9)
    assert _rows(coordinate_table(isb, SEATED))["hip_abduction"]["+q axis now"] == "down"
    assert _rows(coordinate_table(isb, STANDING))["hip_abduction"]["+q axis now"] == "posterior"


@pytest.mark.parametrize("q", [SEATED, STANDING, np.radians([40.0, 25.0, 0.0, 30.0, 0.0])],
                         ids=["seated", "standing", "flexed-abducted"])
def test_rotation_spins_the_thigh_about_its_own_axis_and_never_moves_the_knee(isb, q):
    m = _motion(isb, q, "hip_rotation")
    hip = np.array(isb.point_position("hip")(q), dtype=float).ravel()
    knee = np.array(isb.point_position("knee")(q), dtype=float).ravel()
    np.testing.assert_allclose(m.axis, (hip - knee) / np.linalg.norm(hip - knee), atol=1e-9)
    np.testing.assert_allclose(m.rates["knee"], 0.0, atol=1e-9)
    assert _rows(coordinate_table(isb, q))["hip_rotation"]["knee moves"] == "0 (still)"


def test_internal_rotation_swings_the_hanging_foot_laterally_and_turns_the_toe_in(isb):
    l2, l3 = isb.segments["shank"].length, isb.segments["foot"].length
    seated = _motion(isb, SEATED, "hip_rotation")
    np.testing.assert_allclose(seated.rates["ankle"], l2 * LATERAL, atol=1e-6)
    standing = _motion(isb, STANDING, "hip_rotation")
    np.testing.assert_allclose(standing.rates["ankle"], 0.0, atol=1e-9)  # on the axis
    np.testing.assert_allclose(standing.rates["toe"], -l3 * LATERAL, atol=1e-6)  # medially
    assert _rows(coordinate_table(isb, SEATED))["hip_rotation"]["ankle moves"] == (
        f"{l2 * MM_PER_DEG:.1f} lateral")
    assert _rows(coordinate_table(isb, STANDING))["hip_rotation"]["toe moves"] == (
        f"{l3 * MM_PER_DEG:.1f} medial")


def test_flexion_lifts_the_knee_seated_and_swings_it_forward_standing(isb):
    l1 = isb.segments["thigh"].length
    np.testing.assert_allclose(_motion(isb, SEATED, "hip_flexion").rates["knee"], l1 * UP,
                               atol=1e-6)
    np.testing.assert_allclose(_motion(isb, STANDING, "hip_flexion").rates["knee"],
                               l1 * ANTERIOR, atol=1e-6)
    for q in (SEATED, STANDING):
        row = _rows(coordinate_table(isb, q))["hip_flexion"]
        assert row["+q axis now"] == "lateral" and row["turns about"] == "the pelvis's lateral axis"


def test_knee_and_ankle_rows(isb):
    rows = _rows(coordinate_table(isb, SEATED))
    l2 = isb.segments["shank"].length
    # +knee flexion draws the ankle backwards, under the seat
    assert rows["knee_flexion"]["ankle moves"] == f"{l2 * MM_PER_DEG:.1f} posterior"
    assert rows["knee_flexion"]["knee moves"] == "0 (still)"
    assert rows["ankle_dorsiflexion"]["toe moves"].endswith(" up")  # lifts the toes
    assert _mm_per_deg(_motion(isb, SEATED, "ankle_dorsiflexion").rates["toe"], UP) == (
        pytest.approx(isb.segments["foot"].length * MM_PER_DEG))


def test_supine_reads_as_standing_in_the_pelvis_axes():
    standing = LowerLimb(posture="standing")
    supine = LowerLimb(posture="supine")
    assert coordinate_table(supine, STANDING) == coordinate_table(standing, STANDING)


def test_table_notes_give_the_order_and_the_opensim_mapping(isb):
    text = coordinate_table(isb, SEATED)
    assert "ISB / OpenSim, flexion, then abduction, then internal rotation" in text
    assert "hip_abduction = -hip_adduction_r" in text
    assert "hip_flexion = hip_flexion_r" in text and "hip_rotation = hip_rotation_r" in text
    assert "OPENSIM_COORDINATES" in text
    assert list(_rows(text)) == list(isb.joint_names)


# ------------------------------------------------------------ the paper's order


def test_paper_order_is_labelled_and_its_hip_angles_swap_meaning_standing(paper, isb):
    assert hip_order(paper.chain) == "paper" and hip_order(isb.chain) == "isb"
    text = coordinate_table(paper, STANDING)
    assert "FOR COMPARISON ONLY" in text and "near 90 deg of hip flexion" in text
    rows = _rows(text)
    assert list(rows) == ["hip_rotation", "hip_abduction", "hip_flexion", "knee_flexion",
                          "ankle_dorsiflexion"]
    l1 = paper.segments["thigh"].length
    # standing, the paper's "rotation" swings the knee sideways (an abduction) ...
    np.testing.assert_allclose(_motion(paper, STANDING, "hip_rotation").rates["knee"],
                               l1 * LATERAL, atol=1e-6)
    assert rows["hip_rotation"]["knee moves"] == f"{l1 * MM_PER_DEG:.1f} lateral"
    # ... and its "abduction" spins the thigh about its own axis (the knee stays)
    np.testing.assert_allclose(_motion(paper, STANDING, "hip_abduction").rates["knee"], 0.0,
                               atol=1e-9)
    assert rows["hip_abduction"]["knee moves"] == "0 (still)"


def test_paper_order_seated_measures_the_same_motions_as_isb(paper, isb):
    """At 90 deg of hip flexion the two orders agree, joint by joint."""
    ours, theirs = _rows(coordinate_table(isb, SEATED)), _rows(coordinate_table(paper,
                                                                             PAPER_SEATED))
    for joint in isb.joint_names:
        for col in ("+q axis now", *(f"{p} moves" for p in MOTION_POINTS)):
            assert ours[joint][col] == theirs[joint][col], (joint, col)


# ------------------------------------------------------------ the segment table


@pytest.mark.parametrize("order", ["isb", "paper"])
def test_segment_note_names_the_link_axis_that_carries_each_inertia(isb, paper, order):
    leg = isb if order == "isb" else paper
    text = segment_table(leg)
    for k, seg in ((3, "thigh"), (4, "shank"), (5, "foot")):
        I_long, I_sag, I_trans = leg.segments[seg].inertia
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(f"{seg} {{{k}}}"))
        link = leg.chain.links[k - 1]
        for label, value in (("I_long", I_long), ("I_sag", I_sag), ("I_trans", I_trans)):
            axis = line.split(f"{label} about ")[1][0]
            j = "xyz".index(axis)
            assert link.inertia_matrix[j, j] == pytest.approx(value)  # the chain's data agree
            assert f"{value:.5f}" in line
    if order == "isb":
        assert "I_long about z3 (down" in text and "I_sag about x3 (posterior" in text
        assert "I_trans about y3 (medial" in text and "I_long about x4 (down" in text
        assert "link x" not in text
    else:
        assert "I_long about x3 (down" in text


def test_direction_words():
    assert direction_words([0.0, 1.0, 0.0], bare=True) == "lateral"
    assert direction_words([-0.5, 0.0, 2.0]) == "2.0 anterior + 0.5 down"
    assert direction_words([1e-4, 0.0, 0.0]) == "0 (still)"
    assert direction_words([0.0, -0.1, 0.0], scale=100.0) == "10.0 medial"


# ------------------------------------------------------------ the figure


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_figure_panels_show_what_the_brief_says():
    """The poses drawn: seated +abduction swings the knee laterally in the horizontal
    plane; standing +abduction moves it laterally and up; +rotation never moves the knee
    (standing the toe turns in, seated the hanging foot swings out); the paper's row
    swaps rotation and abduction standing."""
    from emsmpc.io.model_plots import hip_panels, stick_points

    step = math.radians(20.0)
    rows = hip_panels(step_deg=20.0)
    assert [r[0].title.split(",")[0] for r in rows] == ["seated", "standing", "standing"]
    moves = {}
    for r, row in enumerate(rows):
        for p in row:
            a, b = stick_points(p.leg, p.q_base), stick_points(p.leg, p.q_moved)
            moves[r, p.joint] = {n: b[n] - a[n] for n in ("knee", "ankle", "toe")}
    l1 = rows[0][0].leg.segments["thigh"].length
    l2 = rows[0][0].leg.segments["shank"].length
    knee = moves[0, "hip_abduction"]["knee"]  # seated: a horizontal arc
    np.testing.assert_allclose(knee, [0.0, l1 * math.sin(step), -l1 * (1 - math.cos(step))],
                               atol=1e-9)
    knee = moves[1, "hip_abduction"]["knee"]  # standing: lateral and up, frontal plane
    np.testing.assert_allclose(knee, [l1 * (1 - math.cos(step)), l1 * math.sin(step), 0.0],
                               atol=1e-9)
    for r in (0, 1):
        np.testing.assert_allclose(moves[r, "hip_rotation"]["knee"], 0.0, atol=1e-9)
    assert moves[1, "hip_rotation"]["toe"][1] < -0.05  # standing: the toe turns medially
    np.testing.assert_allclose(moves[0, "hip_rotation"]["ankle"],  # seated: the foot swings out
                               [l2 * (1 - math.cos(step)), l2 * math.sin(step), 0.0], atol=1e-9)
    # the paper's order standing: "rotation" abducts, "abduction" spins the thigh
    np.testing.assert_allclose(moves[2, "hip_rotation"]["knee"], moves[1, "hip_abduction"]["knee"],
                               atol=1e-9)
    np.testing.assert_allclose(moves[2, "hip_abduction"]["knee"], 0.0, atol=1e-9)


def test_figure_is_written_at_its_size(tmp_path):
    pytest.importorskip("matplotlib")
    from emsmpc.io.model_plots import plot_hip_coordinates

    out = plot_hip_coordinates(tmp_path / "sub" / "hip.png")
    assert out == tmp_path / "sub" / "hip.png" and out.stat().st_size > 50_000
    assert _png_size(out) == (1440, 1390)  # 3 x 4.8 in by 3 x 4.4 + 0.7 in at 100 dpi
    out2 = plot_hip_coordinates(tmp_path / "two_rows.png", paper_row=False)
    assert _png_size(out2) == (1440, 950)


def test_figure_rejects_bad_values(tmp_path):
    from emsmpc.io.model_plots import hip_panels, plot_hip_coordinates

    with pytest.raises(ConfigError, match=r"\.png"):
        plot_hip_coordinates(tmp_path / "hip.svg")
    with pytest.raises(ConfigError, match="step_deg"):
        hip_panels(step_deg=0.0)
    with pytest.raises(ConfigError, match="step_deg"):
        hip_panels(step_deg=float("nan"))


# ------------------------------------------------------------ the command


def test_cli_prints_the_coordinate_table_and_writes_the_figure(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    png = tmp_path / "hip.png"
    assert main(["model", "--posture", "standing", "--figure", str(png)]) == 0
    out = capsys.readouterr().out
    assert "Which motion each coordinate is" in out
    rows = _rows(out[out.index("Which motion each coordinate is"):])
    assert rows["hip_abduction"]["knee moves"] == "7.4 lateral"
    assert rows["hip_rotation"]["toe moves"] == "3.6 medial"
    assert "q = (0.0, 0.0, 0.0, 0.0, 0.0) deg" in out
    assert f"figure written to {png}" in out
    assert _png_size(png) == (1440, 1390)


def test_cli_hip_order_paper_prints_the_papers_rows(capsys):
    assert main(["model", "--hip-order", "paper"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("HIP ORDER: the paper's Table 2")
    assert "FOR COMPARISON ONLY" in out
    # the seated pose in the paper's order: hip flexion is its third angle
    assert "Frame poses at q = (0.0, 0.0, 90.0, 90.0, 0.0) deg" in out
    dh = out[out.index("Modified DH table"):]
    assert dh.index("hip_rotation") < dh.index("hip_abduction") < dh.index("hip_flexion")
    rows = _rows(out[out.index("Which motion each coordinate is"):])
    assert list(rows)[:3] == ["hip_rotation", "hip_abduction", "hip_flexion"]
    assert rows["hip_rotation"]["+ means"] == "+ internal rotation (only near 90 deg flexion)"
    assert rows["hip_rotation"]["ankle moves"] == "7.6 lateral"  # seated it is a rotation


def test_cli_q_deg_follows_the_chosen_order(capsys):
    # (90, 0, 0, 90, 0) is the seated pose in the ISB order, but 90 deg of the paper's
    # first angle (hip rotation) is outside its range of motion
    assert main(["model", "--hip-order", "paper", "--q-deg", "90", "0", "0", "90", "0"]) == 2
    assert "hip_rotation must be within its range of motion [-50.0, 40.0] deg" in (
        capsys.readouterr().err)
    assert main(["model", "--hip-order", "paper", "--q-deg", "0", "0", "90", "90", "0"]) == 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["model", "--figure", "hip.pdf"], "--figure must be a .png path, got 'hip.pdf'"),
        (["model", "--hip-order", "paper", "--q-deg", "0", "0"], "--q-deg needs 5 angles "
         "(hip_rotation, hip_abduction, hip_flexion, knee_flexion, ankle_dorsiflexion)"),
    ],
)
def test_cli_bad_values_are_clear_errors(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_cli_unknown_hip_order_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["model", "--hip-order", "opensim"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--hip-order" in err and "invalid choice: 'opensim'" in err and "'isb'" in err


def test_cli_figure_without_matplotlib_names_the_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib.backends.backend_agg", None)
    assert main(["model", "--figure", str(tmp_path / "hip.png")]) == 2
    err = capsys.readouterr().err
    assert 'pip install -e ".[plots]"' in err and "--figure" in err
    assert not (tmp_path / "hip.png").exists()
