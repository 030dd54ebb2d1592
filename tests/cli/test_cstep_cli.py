"""``emsmpc cstep``: the RTI step as C, written and compiled into a folder."""

from __future__ import annotations

import numpy as np

from emsmpc.cli import main


def test_cstep_writes_and_builds_k1s_step(tmp_path, capsys):
    """The folder holds the sources, the library, the harness and the first
    linearisation point (one value per decision variable); a second run replaces it."""
    out = tmp_path / "k1"
    assert main(["cstep", "--problem", "K1", "--out", str(out)]) == 0
    for name in ("emsmpc_rti.c", "emsmpc_rti.h", "emsmpc_step_gen.c", "emsmpc_dims.h",
                 "emsmpc_data.h", "emsmpc_harness.c", "libemsmpc_rti.so", "emsmpc_harness",
                 "README.txt"):
        assert (out / name).is_file(), name
    w = np.loadtxt(out / "w_init.txt")
    assert w.shape == (206,) and np.all(np.isfinite(w))
    assert "#define EMSMPC_NW 206" in (out / "emsmpc_dims.h").read_text()
    assert "libemsmpc_rti.so" in (out / "README.txt").read_text()
    assert "wrote the C step for K1" in capsys.readouterr().out
    assert main(["cstep", "--problem", "K1", "--out", str(out), "--sources-only"]) == 0


def test_cstep_refuses_a_folder_with_other_files(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    assert main(["cstep", "--problem", "K1", "--out", str(tmp_path), "--sources-only"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "other files" in err
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_simulate_with_the_c_step(tmp_path, capsys):
    """``simulate --c-step``: the run's QP is the compiled step, and the summary says
    so; an NMPC solver other than the Gauss-Newton SQP is refused by name (exit 2)."""
    out = tmp_path / "run"
    assert main(["simulate", "--problem", "K1", "--c-step", "--duration", "0.4", "--out",
                 str(out)]) == 0
    summary = (out / "summary.txt").read_text()
    assert "controller rti-c-daqp" in summary
    assert "linearisation: the compiled C step (QP by daqp" in summary
    capsys.readouterr()
    assert main(["simulate", "--problem", "K1", "--controller", "nmpc", "--solver", "ipopt",
                 "--c-step", "--out", str(tmp_path / "x")]) == 2
    assert "--c-step is for rti or nmpc's gn solver" in capsys.readouterr().err
