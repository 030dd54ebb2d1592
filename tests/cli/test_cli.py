"""The ``emsmpc model`` command, run the way a user runs it."""

from __future__ import annotations

import numpy as np
import pytest

from emsmpc.cli import main


def test_model_prints_tables_and_writes_loadable_urdf(tmp_path, capsys):
    urdf = tmp_path / "out" / "leg5.urdf"
    assert main(["model", "--urdf", str(urdf)]) == 0
    out = capsys.readouterr().out
    for heading in ("Segments", "Modified DH table", "Frame poses", "Mass matrix D(q)",
                    "Muscle groups"):
        assert heading in out
    assert "de Leva 1996, male" in out
    assert "knee_flexion" in out and "-q4" in out  # the knee sign correction is shown
    assert "knee_extensors" in out and "94.5" in out  # 210 N m x 0.45
    assert urdf.exists()
    pin = pytest.importorskip("pinocchio")
    model = pin.buildModelFromUrdf(str(urdf))
    assert model.nq == 5 and model.existFrame("toe")


def test_model_with_subject_file_and_pose(tmp_path, capsys):
    subject = tmp_path / "s01.toml"
    subject.write_text(
        '[subject]\nname = "s01"\nbody_mass_kg = 60.0\nheight_m = 1.60\nsex = "female"\n'
    )
    assert main(["model", "--subject", str(subject), "--posture", "supine",
                 "--q-deg", "0", "0", "0", "0", "0"]) == 0
    out = capsys.readouterr().out
    assert "s01: 60.0 kg, 1.600 m, female" in out
    assert "de Leva 1996, female" in out
    # the straight leg: knee origin one thigh length below the hip
    thigh = 0.2124 * 1.60
    assert f"(-{thigh:.4f}, +0.0914, +0.0000)" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["model", "--q-deg", "0", "0", "0", "0", "90"], "ankle_dorsiflexion must be within"),
        (["model", "--q-deg", "0", "0"], "--q-deg needs 5 angles"),
        (["model", "--subject", "missing.toml"], "missing.toml"),
    ],
)
def test_model_bad_input_is_a_clear_error(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_default_pose_is_seated():
    from emsmpc.models import LowerLimb

    np.testing.assert_allclose(np.degrees(LowerLimb().q_default), [90, 0, 0, 90, 0])
