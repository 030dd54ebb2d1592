"""Plots of an optimal-control :class:`~emsmpc.ocp.solution.Solution` (PNG files).

    paths = plot_solution(solution, "out/")   # angles, stimulation, activations, torques

Needs matplotlib (``pip install "emsmpc[plots]"``). Uses matplotlib's object API with the
Agg canvas: no pyplot state, no display.

- ``angles.png``: per free joint, q and q_ref in deg vs time; the range of motion is
  drawn as shaded bands outside [q_min, q_max] (the axis always shows both bounds).
- ``stimulation.png``: u per stimulated group, 0..1, as steps (u[k] is held on
  [t_k, t_{k+1})); one panel per joint, the group pushing +q and its antagonist.
- ``activations.png``: the activations a per group at the nodes, same panels.
- ``torques.png``: per free joint, the muscle, passive and seat torques and their sum,
  N m, at the nodes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.models.muscle import muscle_group
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp.solution import Solution

PLOT_NAMES: tuple[str, ...] = ("angles.png", "stimulation.png", "activations.png",
                               "torques.png")
_DPI = 110
#: colours of the group pushing +q and of its antagonist
_PLUS, _MINUS = "tab:blue", "tab:orange"


def _matplotlib() -> tuple[Any, Any, Any]:
    """(Figure, FigureCanvasAgg, Patch), or ModuleNotFoundError naming the extra."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Patch
    except ImportError as exc:
        raise ModuleNotFoundError(
            "plot_solution needs matplotlib, an optional extra: "
            'pip install "emsmpc[plots]" (or pip install matplotlib)'
        ) from exc
    return Figure, FigureCanvasAgg, Patch


def _title(solution: Solution, what: str, description: str) -> str:
    verdict = "success" if solution.success else "FAILED"
    head = description or solution.problem
    return (
        f"{head}\n{what}: {solution.problem}, transcription {solution.transcription}, "
        f"solver {solution.solver}, status {solution.status} ({verdict})"
    )


def _panels(Figure: Any, FigureCanvasAgg: Any, rows: int) -> tuple[Any, np.ndarray]:
    fig = Figure(figsize=(9.0, 1.3 + 2.0 * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axes


def _finish(fig: Any, axes: Sequence[Any], solution: Solution, title: str, path: Path) -> Path:
    t = solution.t
    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(float(t[0]), float(t[-1]) if t.size > 1 else float(t[0]) + 1.0)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=_DPI)
    return path


def _groups_by_joint(solution: Solution) -> list[tuple[str, list[int]]]:
    """(panel label, indices into group_names) per free joint with stimulated groups,
    the group pushing +q first; a group on a joint that is not free gets its own panel."""
    panels: dict[str, list[int]] = {}
    for i, g in enumerate(solution.group_names):
        joint = JOINT_NAMES[muscle_group(g).joint]
        label = joint if joint in solution.joint_names else g
        panels.setdefault(label, []).append(i)
    order = {j: k for k, j in enumerate(solution.joint_names)}
    out = sorted(panels.items(), key=lambda kv: order.get(kv[0], len(order)))
    return [(label, sorted(idx, key=lambda i: -muscle_group(solution.group_names[i]).sign))
            for label, idx in out]


def _group_colour(name: str) -> str:
    return _PLUS if muscle_group(name).sign > 0 else _MINUS


def plot_angles(solution: Solution, path: str | Path, description: str = "") -> Path:
    """``angles.png``: q and q_ref (deg) per free joint, range of motion shaded outside."""
    Figure, FigureCanvasAgg, Patch = _matplotlib()
    s = solution
    fig, axes = _panels(Figure, FigureCanvasAgg, len(s.joint_names))
    rmse = s.rmse_deg()
    for j, (ax, name) in enumerate(zip(axes, s.joint_names, strict=True)):
        q, ref = np.degrees(s.q[:, j]), np.degrees(s.q_ref[:, j])
        lo, hi = math.degrees(float(s.q_min[j])), math.degrees(float(s.q_max[j]))
        data_lo = min(lo, float(np.min(q)), float(np.min(ref)))
        data_hi = max(hi, float(np.max(q)), float(np.max(ref)))
        pad = max(3.0, 0.08 * (data_hi - data_lo))
        view = (data_lo - pad, data_hi + pad)
        ax.axhspan(view[0], lo, color="tab:red", alpha=0.15, lw=0)
        ax.axhspan(hi, view[1], color="tab:red", alpha=0.15, lw=0)
        ax.axhline(lo, color="tab:red", lw=0.8, alpha=0.6)
        ax.axhline(hi, color="tab:red", lw=0.8, alpha=0.6)
        ax.plot(s.t, q, color="tab:blue", lw=2.0,
                label="q (optimised)" if s.success else "q (last iterate, solve FAILED)")
        ax.plot(s.t, ref, color="k", lw=1.0, ls="--", label="q_ref (reference)")
        ax.set_ylim(*view)
        ax.set_ylabel("angle (deg)")
        ax.set_title(
            f"{name}: RMSE {rmse[name]:.2f} deg, range of motion [{lo:.0f}, {hi:.0f}] deg",
            fontsize=9, loc="left",
        )
    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(Patch(color="tab:red", alpha=0.15, lw=0))
    labels.append("outside the range of motion")
    axes[0].legend(handles, labels, fontsize=8, loc="best")
    return _finish(fig, axes, s, _title(s, "joint angles", description), Path(path))


def plot_stimulation(solution: Solution, path: str | Path, description: str = "") -> Path:
    """``stimulation.png``: u (0..1) per group as steps, one panel per joint."""
    Figure, FigureCanvasAgg, _ = _matplotlib()
    s = solution
    panels = _groups_by_joint(s)
    fig, axes = _panels(Figure, FigureCanvasAgg, len(panels))
    u_ext = np.vstack([s.u, s.u[-1:]])  # u[N-1] repeated at t_N so the last step shows
    for ax, (label, idx) in zip(axes, panels, strict=True):
        for i in idx:
            g = s.group_names[i]
            ax.step(s.t, u_ext[:, i], where="post", color=_group_colour(g), lw=1.4,
                    label=f"{g} (max {s.u[:, i].max():.2f})")
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel("u (0..1)")
        ax.set_title(label, fontsize=9, loc="left")
        ax.legend(fontsize=8, loc="upper right")
    title = _title(s, f"stimulation intensity, held per {1e3 * s.dt:.0f} ms interval",
                   description)
    return _finish(fig, axes, s, title, Path(path))


def plot_activations(solution: Solution, path: str | Path, description: str = "") -> Path:
    """``activations.png``: a (0..1) per group at the nodes, one panel per joint."""
    s = solution
    fig, axes = _activation_panels(s)
    return _finish(fig, axes, s, _title(s, "muscle activation", description), Path(path))


def _activation_panels(run: Any) -> tuple[Any, Any]:
    """Figure and axes with a(t) (0..1) per group, one panel per joint; ``run`` is a
    Solution or a closed-loop trace (both have t, a, group_names)."""
    Figure, FigureCanvasAgg, _ = _matplotlib()
    panels = _groups_by_joint(run)
    fig, axes = _panels(Figure, FigureCanvasAgg, len(panels))
    for ax, (label, idx) in zip(axes, panels, strict=True):
        for i in idx:
            g = run.group_names[i]
            ax.plot(run.t, run.a[:, i], color=_group_colour(g), lw=1.4,
                    label=f"{g} (max {run.a[:, i].max():.2f})")
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel("activation (0..1)")
        ax.set_title(label, fontsize=9, loc="left")
        ax.legend(fontsize=8, loc="upper right")
    return fig, axes


def plot_torques(solution: Solution, path: str | Path, description: str = "") -> Path:
    """``torques.png``: per free joint, muscle, passive, seat and total torque (N m)."""
    Figure, FigureCanvasAgg, _ = _matplotlib()
    s = solution
    fig, axes = _panels(Figure, FigureCanvasAgg, len(s.joint_names))
    total = s.tau_muscle + s.tau_passive + s.tau_seat
    for j, (ax, name) in enumerate(zip(axes, s.joint_names, strict=True)):
        ax.axhline(0.0, color="0.6", lw=0.8)
        ax.plot(s.t, s.tau_muscle[:, j], color="tab:blue", lw=1.4, label="muscle")
        ax.plot(s.t, s.tau_passive[:, j], color="tab:green", lw=1.2, label="passive")
        ax.plot(s.t, s.tau_seat[:, j], color="tab:brown", lw=1.2, label="seat")
        ax.plot(s.t, total[:, j], color="k", lw=1.4, ls="--",
                label="total (muscle + passive + seat)")
        ax.set_ylabel("torque (N m)")
        ax.set_title(f"{name} (+ in the +q direction)", fontsize=9, loc="left")
    axes[0].legend(fontsize=8, loc="best", ncols=2)
    title = _title(s, "joint torques (gravity and inertia not included)", description)
    return _finish(fig, axes, s, title, Path(path))


def plot_solution(
    solution: Solution, out_dir: str | Path, *, description: str = ""
) -> list[Path]:
    """Write angles.png, stimulation.png, activations.png and torques.png into
    ``out_dir`` (created); returns their paths. ``description``: the problem's one line,
    shown in the titles. Raises ModuleNotFoundError naming the extra without matplotlib.
    """
    _matplotlib()  # fail before creating anything
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writers = (plot_angles, plot_stimulation, plot_activations, plot_torques)
    return [w(solution, out / name, description)
            for w, name in zip(writers, PLOT_NAMES, strict=True)]


__all__ = [
    "PLOT_NAMES",
    "plot_activations",
    "plot_angles",
    "plot_solution",
    "plot_stimulation",
    "plot_torques",
]
