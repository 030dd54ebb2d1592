"""Plots of a closed-loop :class:`~emsmpc.sim.closed_loop.ClosedLoopTrace` (PNG files).

    paths = plot_trace(trace, "out/")   # angles, stimulation, activations, solve_times

Needs matplotlib (``pip install "emsmpc[plots]"``); the Agg canvas, no pyplot state.

- ``angles.png``: per free joint, the plant's true q and q_ref in deg vs time, the
  controller's measured q as faint dots, the range of motion shaded outside
  [q_min, q_max].
- ``stimulation.png``: the stimulation the plant received (after its delay, if any)
  per group, 0..1, as steps; samples where the controller fell back are marked.
- ``activations.png``: the plant's true activations per group.
- ``solve_times.png``: histogram of the controller's solve time per sample (ms) with the
  deadline; RTI's preparation/feedback split when the controller reports one; the solve
  time against simulated time.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.io.solution_plots import (
    _DPI,
    _activation_panels,
    _finish,
    _group_colour,
    _groups_by_joint,
    _matplotlib,
    _panels,
)
from emsmpc.sim.closed_loop import ClosedLoopTrace

PLOT_NAMES: tuple[str, ...] = ("angles.png", "stimulation.png", "activations.png",
                               "solve_times.png")
_ROM = "tab:red"


def _mpl() -> tuple[Any, Any, Any]:
    try:
        return _matplotlib()
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(str(exc).replace("plot_solution", "plot_trace")) from None


def _title(trace: ClosedLoopTrace, what: str) -> str:
    m = trace.metrics
    if len(trace.joint_names) == 1:
        rmse = f"RMSE {m['rmse_deg'][trace.joint_names[0]]:.2f} deg"
    else:
        rmse = f"RMSE {m['rmse_deg_overall']:.2f} deg overall"
    n_fb = sum(m["fallbacks"].values())
    return (f"{trace.problem} closed loop, controller {trace.controller}, noise {trace.noise}, "
            f"seed {trace.seed}: {rmse}, {n_fb} fallback{'s' if n_fb != 1 else ''}\n{what}")


def _rom_bands(ax: Any, lo: float, hi: float, data: np.ndarray) -> None:
    """Shade outside [lo, hi] (deg) and set the view to show both bounds and the data."""
    finite = data[np.isfinite(data)]
    data_lo = min(lo, float(finite.min())) if finite.size else lo
    data_hi = max(hi, float(finite.max())) if finite.size else hi
    pad = max(3.0, 0.08 * (data_hi - data_lo))
    view = (data_lo - pad, data_hi + pad)
    ax.axhspan(view[0], lo, color=_ROM, alpha=0.15, lw=0)
    ax.axhspan(hi, view[1], color=_ROM, alpha=0.15, lw=0)
    ax.axhline(lo, color=_ROM, lw=0.8, alpha=0.6)
    ax.axhline(hi, color=_ROM, lw=0.8, alpha=0.6)
    ax.set_ylim(*view)


def plot_angles(trace: ClosedLoopTrace, path: str | Path) -> Path:
    """``angles.png``: true q, q_ref and measured q (deg) per free joint, RoM shaded."""
    Figure, FigureCanvasAgg, Patch = _mpl()
    tr = trace
    fig, axes = _panels(Figure, FigureCanvasAgg, len(tr.joint_names))
    m = tr.metrics
    for j, (ax, name) in enumerate(zip(axes, tr.joint_names, strict=True)):
        q, ref = np.degrees(tr.q[:, j]), np.degrees(tr.q_ref[:, j])
        meas = np.degrees(tr.q_meas[:, j])
        lo, hi = math.degrees(float(tr.q_min[j])), math.degrees(float(tr.q_max[j]))
        _rom_bands(ax, lo, hi, np.concatenate([q, ref]))
        ax.plot(tr.t_s, meas, ls="none", marker=".", ms=2.5, color="tab:gray", alpha=0.35,
                label=f"q measured ({tr.noise} noise)")
        ax.plot(tr.t, ref, color="k", lw=1.0, ls="--", label="q_ref (reference)")
        ax.plot(tr.t, q, color="tab:blue", lw=1.6, label="q (plant, true)")
        ax.set_ylabel("angle (deg)")
        ax.set_title(
            f"{name}: RMSE {m['rmse_deg'][name]:.2f} deg, peak error "
            f"{m['peak_error_deg'][name]:.2f} deg, range of motion [{lo:.0f}, {hi:.0f}] deg",
            fontsize=9, loc="left",
        )
    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(Patch(color=_ROM, alpha=0.15, lw=0))
    labels.append("outside the range of motion")
    axes[0].legend(handles, labels, fontsize=8, loc="best")
    return _finish(fig, axes, tr, _title(tr, "joint angles"), Path(path))


def plot_stimulation(trace: ClosedLoopTrace, path: str | Path) -> Path:
    """``stimulation.png``: applied u (0..1) per group as steps; fallbacks marked."""
    Figure, FigureCanvasAgg, _ = _mpl()
    tr = trace
    panels = _groups_by_joint(tr)
    fig, axes = _panels(Figure, FigureCanvasAgg, len(panels))
    fb = np.array([bool(f) for f in tr.fallback])
    for ax, (label, idx) in zip(axes, panels, strict=True):
        for i in idx:
            g = tr.group_names[i]
            # u_applied[i] was applied over the interval that ends at t[i]
            ax.step(tr.t, tr.u_applied[:, i], where="pre", color=_group_colour(g), lw=1.2,
                    label=f"{g} (max {tr.u_applied[:, i].max():.2f})")
        if fb.any():
            ax.plot(tr.t_s[fb], np.full(int(fb.sum()), 1.035), ls="none", marker="|",
                    color="tab:red", ms=8, label=f"fallback ({int(fb.sum())} samples)")
        ax.set_ylim(-0.03, 1.07)
        ax.set_ylabel("u (0..1)")
        ax.set_title(label, fontsize=9, loc="left")
        ax.legend(fontsize=8, loc="best")
    dt_ms = 1e3 * float(tr.t_s[1] - tr.t_s[0]) if tr.t_s.size > 1 else float("nan")
    what = (f"stimulation intensity applied to the plant (safety-limited, held per "
            f"{dt_ms:.0f} ms sample)")
    return _finish(fig, axes, tr, _title(tr, what), Path(path))


def plot_activations(trace: ClosedLoopTrace, path: str | Path) -> Path:
    """``activations.png``: the plant's activations a (0..1) per group."""
    fig, axes = _activation_panels(trace)
    return _finish(fig, axes, trace, _title(trace, "muscle activation (plant, true)"),
                   Path(path))


def _plain_log_ticks(axis: Any) -> None:
    """Tick labels of a log axis as plain numbers (0.5, 2, 20), not powers of ten."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    axis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def _bins(values_ms: list[np.ndarray], deadline_ms: float) -> tuple[np.ndarray, bool]:
    """Histogram bin edges over all values and the deadline; log-spaced (and True) when
    they span more than a factor 20."""
    pos = np.concatenate([v[v > 0] for v in values_ms] + [np.array([deadline_ms])])
    lo, hi = float(pos.min()), float(pos.max())
    if hi / lo > 20.0:
        return np.geomspace(lo / 1.05, hi * 1.05, 50), True
    return np.linspace(0.0, hi * 1.05, 50), False


def plot_solve_times(trace: ClosedLoopTrace, path: str | Path) -> Path:
    """``solve_times.png``: solve-time histogram (ms) with the deadline, RTI's split,
    solve time against simulated time."""
    Figure, FigureCanvasAgg, _ = _mpl()
    tr = trace
    solve = 1e3 * np.asarray(tr.solve_time_s, float)
    prep = 1e3 * np.asarray(tr.prep_time_s, float)
    feed = 1e3 * np.asarray(tr.feedback_time_s, float)
    split = bool(np.any(prep > 0) or np.any(feed > 0))
    deadline = 1e3 * tr.deadline_s
    rows = 3 if split else 2
    fig = Figure(figsize=(9.0, 1.3 + 2.2 * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, squeeze=False)[:, 0]
    edges, log = _bins([solve, prep, feed] if split else [solve], deadline)
    m = tr.metrics
    st = m["solve_time_s"]
    ax = axes[0]
    ran = solve[solve > 0] if log else solve
    ax.hist(ran, bins=edges, color="tab:blue", alpha=0.8, label=f"solve time ({solve.size} "
            "samples)")
    ax.axvline(deadline, color="tab:red", lw=1.6,
               label=f"deadline {deadline:g} ms ({m['deadline_misses']} misses)")
    ax.axvline(1e3 * st["median"], color="k", lw=1.0, ls="--",
               label=f"median {1e3 * st['median']:.2f} ms")
    ax.axvline(1e3 * st["p99"], color="k", lw=1.0, ls=":",
               label=f"p99 {1e3 * st['p99']:.2f} ms (max {1e3 * st['max']:.2f})")
    ax.set_ylabel("samples")
    ax.set_title("solve time per sample (the optimiser's wall time)", fontsize=9, loc="left")
    ax.legend(fontsize=8, loc="upper right")
    if split:
        ax = axes[1]
        ax.hist(prep[prep > 0] if log else prep, bins=edges, histtype="step", lw=1.6,
                color="tab:green",
                label=f"preparation (linearise), median {np.median(prep):.2f} ms")
        ax.hist(feed[feed > 0] if log else feed, bins=edges, histtype="step", lw=1.6,
                color="tab:purple", label=f"feedback (QP), median {np.median(feed):.2f} ms")
        ax.axvline(deadline, color="tab:red", lw=1.6, label="deadline")
        ax.set_ylabel("samples")
        ax.set_title("RTI: preparation and feedback phases", fontsize=9, loc="left")
        ax.legend(fontsize=8, loc="upper right")
    for a in axes[: rows - 1]:
        a.set_xlabel("time per sample (ms)")
        if log:
            a.set_xscale("log")
            _plain_log_ticks(a.xaxis)
        a.set_xlim(float(edges[0]), float(edges[-1]))
        a.grid(True, alpha=0.3)
    ax = axes[-1]
    ax.plot(tr.t_s, solve, color="tab:blue", lw=0.8, label="solve time")
    fb = np.array([bool(f) for f in tr.fallback])
    if fb.any():
        ax.plot(tr.t_s[fb], solve[fb], ls="none", marker="x", color="tab:red", ms=5,
                label=f"fallback ({int(fb.sum())})")
    ax.axhline(deadline, color="tab:red", lw=1.6, label="deadline")
    if log:
        ax.set_yscale("log")
        _plain_log_ticks(ax.yaxis)
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("solve time (ms)")
    ax.set_xlim(float(tr.t_s[0]), float(tr.t[-1]) if tr.t.size > 1 else 1.0)
    ax.set_title("solve time against simulated time", fontsize=9, loc="left")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(True, alpha=0.3)
    fig.suptitle(_title(tr, "controller timing"), fontsize=9)
    out = Path(path)
    fig.savefig(out, dpi=_DPI)
    return out


def plot_trace(trace: ClosedLoopTrace, out_dir: str | Path) -> list[Path]:
    """Write angles.png, stimulation.png, activations.png and solve_times.png into
    ``out_dir`` (created); returns their paths. Raises ModuleNotFoundError naming the
    extra without matplotlib."""
    _mpl()  # fail before creating anything
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writers = (plot_angles, plot_stimulation, plot_activations, plot_solve_times)
    return [w(trace, out / name) for w, name in zip(writers, PLOT_NAMES, strict=True)]


__all__ = [
    "PLOT_NAMES",
    "plot_activations",
    "plot_angles",
    "plot_solve_times",
    "plot_stimulation",
    "plot_trace",
]
