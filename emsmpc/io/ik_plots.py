"""Plot of an IMU inverse-kinematics run (``ik.png``).

One panel per joint (deg, the range of motion shaded), one for the pelvis's three
angles (deg) and one for the fit's RMS orientation error per frame (deg). Needs
matplotlib (``pip install "emsmpc[plots]"``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.io.imu_files import IkRun
from emsmpc.io.solution_plots import (
    _TRUE,
    _finish,
    _layout,
    _legend,
    _matplotlib,
    _rom_bands,
    _rom_handle,
    _save,
    joint_label,
)
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.opensim_frames import PELVIS_COORDINATES
from emsmpc.models.subject import JOINT_NAMES

_PELVIS_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def ik_figure(run: IkRun, limb: LowerLimb) -> Any:
    """The figure of ``ik.png`` (module docstring)."""
    _, _, Patch = _matplotlib()
    fig, axes, cells = _layout([1.6] * 5 + [1.6, 1.3])
    for j, name in enumerate(JOINT_NAMES):
        ax = axes[j]
        q = np.degrees(run.q[:, j])
        lo, hi = math.degrees(float(limb.q_min[j])), math.degrees(float(limb.q_max[j]))
        _rom_bands(ax, lo, hi, q)
        (h,) = ax.plot(run.t, q, color=_TRUE, lw=1.4)
        state = "free" if name in run.free_joints else "locked"
        ax.set_ylabel("angle (deg)")
        ax.set_title(f"{joint_label(name)} ({state}): {q.min():.1f} to {q.max():.1f} deg, "
                     f"range of motion [{lo:.0f}, {hi:.0f}] deg", fontsize=9, loc="left")
        if j == 0:
            _legend(cells[0], [(h, "q from the IMUs"), _rom_handle(Patch)])
    ax = axes[5]
    handles = []
    for i, name in enumerate(PELVIS_COORDINATES):
        (h,) = ax.plot(run.t, np.degrees(run.pelvis[:, i]), color=_PELVIS_COLOURS[i], lw=1.2)
        handles.append((h, name))
    ax.set_ylabel("angle (deg)")
    ax.set_title("pelvis orientation in ground (OpenSim's pelvis coordinates)", fontsize=9,
                 loc="left")
    _legend(cells[5], handles)
    ax = axes[6]
    (h,) = ax.plot(run.t, run.rms_error_deg, color="k", lw=1.0)
    ax.set_ylabel("error (deg)")
    ax.set_ylim(0.0, max(0.1, 1.1 * float(np.max(run.rms_error_deg))))
    ax.set_title(f"RMS orientation error of the fit per frame: median "
                 f"{np.median(run.rms_error_deg):.2f} deg", fontsize=9, loc="left")
    _legend(cells[6], [(h, "over the IMUs\n(" + ", ".join(run.labels) + ")")])
    src = run.source.name if run.source is not None else "a table"
    title = (f"Joint angles from IMU inverse kinematics (deg)\n{src}, {run.side} leg, "
             f"{run.t.size} frames, calibration {Path(run.calibration.source).name}, rates "
             f"from {run.velocity_source}")
    return _finish(fig, axes, run.t, title)


def plot_ik(run: IkRun, limb: LowerLimb, path: str | Path) -> Path:
    """Write ``ik.png`` (see :func:`ik_figure`); returns the path."""
    return _save(ik_figure(run, limb), path)


__all__ = ["ik_figure", "plot_ik"]
