"""Plots of an optimal-control :class:`~emsmpc.ocp.solution.Solution` (PNG files).

    paths = plot_solution(solution, "out/")   # angles, stimulation, activations, torques
    fig = angles_figure(solution)             # the same figure, unsaved (for tests)

Needs matplotlib (``pip install "emsmpc[plots]"``). Uses matplotlib's object API with the
Agg canvas: no pyplot state, no display. Every figure has a two-line title (what is shown;
the problem, transcription, solver and status), axis labels with units, and its legends in
a column right of the panels, so no legend covers data.

- ``angles.png``: per free joint, q and q_ref in deg vs time with the range of motion
  shaded outside [q_min, q_max] (the axis always shows both bounds), and below it the
  tracking error q - q_ref in deg on a scale of at most +-5 deg; an error beyond the
  scale is marked at its edge and its peak stated.
- ``stimulation.png``: u per stimulated group (0..1, left axis) as steps (u[k] is held
  on [t_k, t_{k+1})), with the stimulator's unit on the right axis: mA at the fixed pulse
  width (mode "current") or us at the fixed current (mode "pulse_width"). One panel per
  joint; each group named and coloured the same in every figure.
- ``activations.png``: the activations a per group at the nodes, same panels and colours.
- ``torques.png``: per free joint, the muscle, passive, seat and gravity torques and the
  net torque (their sum, which equals the inertial and Coriolis terms D(q) qdd +
  C(q, qd) qd), N m, at the nodes. A solution without ``tau_gravity`` (an old file) shows
  muscle + passive + seat instead and says gravity is missing.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.models.muscle import DeviceProfile, muscle_group
from emsmpc.models.subject import JOINT_NAMES
from emsmpc.ocp.solution import Solution

PLOT_NAMES: tuple[str, ...] = ("angles.png", "stimulation.png", "activations.png",
                               "torques.png")
_DPI = 110
_WIDTH_IN = 11.0
_ROM = "tab:red"
_REF = "k"
_TRUE = "tab:blue"
#: How the controller's measured samples are drawn (readable, behind the true q).
_MEASURED: dict[str, Any] = {"ls": "none", "marker": "o", "ms": 3.2, "mew": 0,
                             "color": "tab:purple", "alpha": 0.55, "zorder": 3}

#: Readable name of each muscle group: the movement, and the main muscles in brackets.
GROUP_LABELS: dict[str, str] = {
    "hip_internal_rotators": "hip internal rotators (TFL, anterior gluteus medius)",
    "hip_external_rotators": "hip external rotators (deep rotators, gluteus maximus)",
    "hip_abductors": "hip abductors (gluteus medius and minimus)",
    "hip_adductors": "hip adductors (adductor longus, brevis, magnus)",
    "hip_flexors": "hip flexors (iliopsoas, rectus femoris)",
    "hip_extensors": "hip extensors (gluteus maximus, hamstrings)",
    "knee_flexors": "knee flexors (hamstrings)",
    "knee_extensors": "knee extensors (quadriceps)",
    "ankle_dorsiflexors": "ankle dorsiflexors (tibialis anterior)",
    "ankle_plantarflexors": "ankle plantarflexors (gastrocnemius, soleus)",
}
#: One colour per muscle group, the same in the stimulation and activation plots of every
#: problem (no red: red marks the range of motion, deadlines and fallbacks).
GROUP_COLOURS: dict[str, str] = {
    "hip_internal_rotators": "tab:cyan",
    "hip_external_rotators": "tab:pink",
    "hip_abductors": "tab:purple",
    "hip_adductors": "tab:olive",
    "hip_flexors": "tab:green",
    "hip_extensors": "tab:brown",
    "knee_flexors": "tab:blue",
    "knee_extensors": "tab:orange",
    "ankle_dorsiflexors": "navy",
    "ankle_plantarflexors": "darkgoldenrod",
}
#: The +q direction of each joint, in words (for the sign of the tracking error).
_PLUS_DIRECTION: dict[str, str] = {
    "hip_rotation": "internal rotation",
    "hip_abduction": "abduction",
    "hip_flexion": "flexion",
    "knee_flexion": "flexion",
    "ankle_dorsiflexion": "dorsiflexion",
}
#: Half-ranges (deg) the tracking-error panel chooses from; the largest is the cap.
ERROR_SCALES_DEG: tuple[float, ...] = (1.0, 2.0, 3.0, 5.0)
#: Upper limits of the u axis (0..1) the stimulation and activation panels choose from.
_U_TOPS: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)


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


# ---------------------------------------------------------------- shared helpers


def group_label(name: str) -> str:
    """Readable name of a muscle group ("knee extensors (quadriceps)")."""
    return GROUP_LABELS.get(name, name.replace("_", " "))


def group_colour(name: str) -> str:
    """The group's colour in every stimulation and activation plot."""
    return GROUP_COLOURS.get(name, "tab:gray")


def joint_label(name: str) -> str:
    """Readable joint name ("knee flexion")."""
    return name.replace("_", " ")


def device_scale(device: DeviceProfile) -> tuple[float, str]:
    """(device units per unit of u, axis label) of the stimulator's varied quantity.

    Mode "current": mA per unit u (u = 1 is ``current_ma``) at the fixed pulse width;
    mode "pulse_width": us per unit u (u = 1 is ``pulse_width_us``) at the fixed current.
    """
    if device.mode == "current":
        return float(device.current_ma), (
            f"current (mA) at {device.pulse_width_us:g} us, {device.frequency_hz:g} Hz")
    return float(device.pulse_width_us), (
        f"pulse width (us) at {device.current_ma:g} mA, {device.frequency_hz:g} Hz")


def _device_value(u: float, device: DeviceProfile | None) -> str:
    """u in the device's unit, e.g. "36 mA" (empty without a device)."""
    if device is None:
        return ""
    per_u, _ = device_scale(device)
    unit = "mA" if device.mode == "current" else "us"
    return f" = {u * per_u:.0f} {unit}"


def _device_axis(ax: Any, device: DeviceProfile | None) -> Any:
    """A right-hand y-axis showing u in the device's unit (None without a device)."""
    if device is None:
        ax.text(1.005, 0.5, "device unknown:\nu only", transform=ax.transAxes, fontsize=7,
                va="center", ha="left", color="0.4")
        return None
    per_u, label = device_scale(device)
    sec = ax.secondary_yaxis("right", functions=(lambda u: u * per_u, lambda v: v / per_u))
    sec.set_ylabel(label.replace(" at ", "\nat "), fontsize=8)
    sec.tick_params(labelsize=8)
    return sec


def _plural(n: int, word: str, plural: str | None = None) -> str:
    """ "1 sample", "3 samples"."""
    return f"{n} {word if n == 1 else plural or word + 's'}"


def _u_top(values: Sequence[np.ndarray]) -> float:
    """The u-axis top: the first of 0.2, 0.3, ... 1.0 above 1.15 x the largest value."""
    peak = max((float(np.nanmax(v)) for v in values if np.size(v)), default=0.0)
    return next((top for top in _U_TOPS if top >= 1.15 * peak), 1.0)


def error_half_range(err_deg: np.ndarray) -> float:
    """deg, half-range of the tracking-error panel: the smallest of
    :data:`ERROR_SCALES_DEG` above 1.15 x the largest |error|, capped at the last, so a
    2 deg error always spans at least a fifth of the panel."""
    finite = np.abs(err_deg[np.isfinite(err_deg)])
    peak = float(finite.max()) if finite.size else 0.0
    return next((h for h in ERROR_SCALES_DEG if h >= 1.15 * peak), ERROR_SCALES_DEG[-1])


def _excursion_peaks(err: np.ndarray, half: float) -> list[int]:
    """Index of the largest |err| in each contiguous run beyond +-half."""
    over = np.abs(err) > half
    if not over.any():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], over.astype(int), [0]])))
    return [int(s + np.argmax(np.abs(err[s:e]))) for s, e in zip(edges[::2], edges[1::2],
                                                                   strict=True)]


def _error_panel(ax: Any, t: np.ndarray, err_deg: np.ndarray, joint: str, label: str,
                 measured: tuple[np.ndarray, np.ndarray, str] | None = None,
                 **line: Any) -> list[tuple[Any, str]]:
    """Draw q - q_ref (deg) on a zoomed symmetric scale (from ``err_deg`` alone); errors
    beyond it are marked at the edge. ``measured``: (t, error deg, label) of the
    controller's samples, drawn as dots. Returns (handle, label) pairs for the legend."""
    from matplotlib.ticker import FuncFormatter

    half = error_half_range(err_deg)
    ax.axhline(0.0, color=_REF, lw=0.8, ls="--")
    (h_line,) = ax.plot(t, err_deg, color=_TRUE, lw=1.3, zorder=4, **line)
    entries = [(h_line, label)]
    if measured is not None:
        t_m, e_m, m_label = measured
        (h_m,) = ax.plot(t_m, e_m, **_MEASURED)
        n_off = int(np.sum(np.abs(e_m) > half))
        if n_off:
            m_label += f"\n{n_off} of {e_m.size} samples off scale"
        entries.append((h_m, m_label))
    peaks = _excursion_peaks(err_deg, half)
    if peaks:
        idx = np.array(peaks)
        up, down = idx[err_deg[idx] > 0], idx[err_deg[idx] < 0]
        marks = [ax.plot(t[i], np.full(i.size, edge), ls="none", marker=m, color=_ROM, ms=6,
                         clip_on=False, zorder=5)[0]
                 for i, edge, m in ((up, half, "^"), (down, -half, "v")) if i.size]
        beyond = float(np.mean(np.abs(err_deg) > half)) * 100.0
        share = f"{beyond:.0f} %" if beyond >= 1.0 else "< 1 %"
        peak = float(np.max(np.abs(err_deg)))
        entries.append((tuple(marks), f"error beyond ±{half:g} deg (off scale):\n"
                                      f"{share} of the time, peak {peak:.1f} deg"))
    ax.set_ylim(-half, half)
    ax.set_yticks(np.linspace(-half, half, 5))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.set_ylabel("error (deg)")
    plus = _PLUS_DIRECTION.get(joint, "+q")
    ax.set_title(f"{joint_label(joint)}: tracking error q - q_ref "
                 f"(> 0: more {plus} than the reference)", fontsize=9, loc="left")
    return entries


def _rom_bands(ax: Any, lo: float, hi: float, data: np.ndarray) -> None:
    """Shade outside [lo, hi] (deg) and set the view to show both bounds and the data."""
    finite = data[np.isfinite(data)]
    data_lo = min(lo, float(finite.min())) if finite.size else lo
    data_hi = max(hi, float(finite.max())) if finite.size else hi
    pad = max(3.0, 0.08 * (data_hi - data_lo))
    view = (data_lo - pad, data_hi + pad)
    ax.axhspan(view[0], lo, color=_ROM, alpha=0.12, lw=0)
    ax.axhspan(hi, view[1], color=_ROM, alpha=0.12, lw=0)
    ax.axhline(lo, color=_ROM, lw=0.8, alpha=0.6)
    ax.axhline(hi, color=_ROM, lw=0.8, alpha=0.6)
    ax.set_ylim(*view)


def _rom_handle(Patch: Any) -> tuple[Any, str]:
    return Patch(color=_ROM, alpha=0.12, lw=0), "outside the range of motion"


def _layout(heights: Sequence[float], *, width: float = _WIDTH_IN,
            sharex: bool = True) -> tuple[Any, list[Any], list[Any]]:
    """Figure with one panel per entry of ``heights`` (in) in a column, and beside each
    panel a legend cell (axis off) so legends never cover data. Returns (fig, panels,
    legend cells)."""
    Figure, FigureCanvasAgg, _ = _matplotlib()
    fig = Figure(figsize=(width, 1.0 + float(sum(heights))), layout="constrained")
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(len(heights), 2, height_ratios=list(heights),
                          width_ratios=(1.0, 0.36))
    axes: list[Any] = []
    cells: list[Any] = []
    for r in range(len(heights)):
        ax = fig.add_subplot(gs[r, 0], sharex=axes[0] if axes and sharex else None)
        axes.append(ax)
        cell = fig.add_subplot(gs[r, 1])
        cell.set_axis_off()
        cells.append(cell)
    if sharex:
        for ax in axes[:-1]:
            ax.tick_params(labelbottom=False)
    return fig, axes, cells


def _legend(cell: Any, entries: Sequence[tuple[Any, str]], title: str | None = None) -> Any:
    """Put the (handle, label) pairs into a legend cell, top left."""
    if not entries:
        return None
    from matplotlib.legend_handler import HandlerTuple

    handles, labels = zip(*entries, strict=True)
    return cell.legend(handles, labels, loc="upper left", fontsize=8, frameon=False,
                       borderaxespad=0.0, title=title, title_fontsize=8, alignment="left",
                       handler_map={tuple: HandlerTuple(ndivide=None)})


def _finish(fig: Any, axes: Sequence[Any], t: np.ndarray, title: str) -> Any:
    """x axis in s over t, grids, the figure's title; returns the figure."""
    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(float(t[0]), float(t[-1]) if t.size > 1 else float(t[0]) + 1.0)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(wrap_title(title), fontsize=10)
    return fig


def wrap_title(title: str, width: int = 125) -> str:
    """``title`` with each line wrapped at ``width`` characters (a figure 11 in wide
    holds about 140 at 10 pt), so long problem descriptions are not cut at the edges."""
    return "\n".join(textwrap.fill(line, width) or line for line in title.split("\n"))


def _save(fig: Any, path: str | Path) -> Path:
    out = Path(path)
    fig.savefig(out, dpi=_DPI)
    return out


def _groups_by_joint(solution: Any) -> list[tuple[str, list[int]]]:
    """(joint, indices into group_names) per free joint with stimulated groups, the group
    pushing +q first; a group on a joint that is not free gets its own panel (named by
    the group). ``solution`` is a Solution or a closed-loop trace."""
    panels: dict[str, list[int]] = {}
    for i, g in enumerate(solution.group_names):
        joint = JOINT_NAMES[muscle_group(g).joint]
        label = joint if joint in solution.joint_names else g
        panels.setdefault(label, []).append(i)
    order = {j: k for k, j in enumerate(solution.joint_names)}
    out = sorted(panels.items(), key=lambda kv: order.get(kv[0], len(order)))
    return [(label, sorted(idx, key=lambda i: -muscle_group(solution.group_names[i]).sign))
            for label, idx in out]


def _panel_title(label: str) -> str:
    if label in JOINT_NAMES:
        return f"{joint_label(label)}: stimulated groups"
    return f"{group_label(label)} (its joint is not free)"


def _group_panels(
    run: Any,
    values: np.ndarray,
    *,
    ylabel: str,
    step: str | None,
    t: np.ndarray,
    heights: float = 1.7,
    device: DeviceProfile | None = None,
    device_axis: bool = False,
    extra_rows: Sequence[float] = (),
    peak_values: np.ndarray | None = None,
) -> tuple[Any, list[Any], list[Any], float]:
    """Figure with ``values`` (rows over ``t``, one column per group, 0..1) per joint
    panel: steps (``step`` "pre"/"post") or lines (None); the device's unit on the right
    if ``device_axis`` (a note instead without a device). ``extra_rows``: heights (in)
    of further panels below. ``peak_values``: what the legend's "max" is taken over
    (default ``values``). Returns (fig, panels, legend cells, u-axis top)."""
    panels = _groups_by_joint(run)
    fig, axes, cells = _layout([heights] * len(panels) + list(extra_rows))
    peaks = values if peak_values is None else peak_values
    top = _u_top([values])
    for ax, cell, (label, idx) in zip(axes, cells, panels, strict=False):
        entries = []
        for i in idx:
            g = run.group_names[i]
            kw = {"color": group_colour(g), "lw": 1.4, "zorder": 3}
            if step is None:
                (h,) = ax.plot(t, values[:, i], **kw)
            else:
                (h,) = ax.step(t, values[:, i], where=step, **kw)
            mx = float(np.max(peaks[:, i])) if peaks.size else 0.0
            entries.append((h, f"{group_label(g)}\nmax {mx:.2f}{_device_value(mx, device)}"))
        ax.set_ylim(0.0, top)
        ax.set_ylabel(ylabel)
        ax.set_title(_panel_title(label), fontsize=9, loc="left")
        if device_axis:
            _device_axis(ax, device)
        _legend(cell, entries)
    return fig, axes, cells, top


def _scale_note(top: float) -> str:
    return "" if top >= 1.0 else f"; axis 0 to {top:g} of full scale 1"


# ---------------------------------------------------------------- the figures


def _title(solution: Solution, what: str, description: str) -> str:
    verdict = "success" if solution.success else "FAILED"
    head = description or solution.problem
    return (
        f"{what}\n{head} (offline optimisation): transcription {solution.transcription}, "
        f"solver {solution.solver}, status {solution.status} ({verdict})"
    )


def angles_figure(solution: Solution, description: str = "") -> Any:
    """Figure of ``angles.png``: per free joint, q and q_ref (deg) with the range of
    motion shaded outside [q_min, q_max], and the tracking error q - q_ref (deg)."""
    _, _, Patch = _matplotlib()
    s = solution
    nq = len(s.joint_names)
    fig, axes, cells = _layout([2.0, 1.25] * nq)
    rmse, peak = s.rmse_deg(), s.peak_error_deg()
    q_label = "q (optimised)" if s.success else "q (last iterate, solve FAILED)"
    for j, name in enumerate(s.joint_names):
        ax, ax_err = axes[2 * j], axes[2 * j + 1]
        q, ref = np.degrees(s.q[:, j]), np.degrees(s.q_ref[:, j])
        lo, hi = math.degrees(float(s.q_min[j])), math.degrees(float(s.q_max[j]))
        _rom_bands(ax, lo, hi, np.concatenate([q, ref]))
        (h_ref,) = ax.plot(s.t, ref, color=_REF, lw=1.0, ls="--")
        (h_q,) = ax.plot(s.t, q, color=_TRUE, lw=1.8)
        ax.set_ylabel("angle (deg)")
        ax.set_title(
            f"{joint_label(name)}: RMSE {rmse[name]:.2f} deg, peak error "
            f"{peak[name]:.2f} deg, range of motion [{lo:.0f}, {hi:.0f}] deg",
            fontsize=9, loc="left",
        )
        if j == 0:
            _legend(cells[0], [(h_q, q_label), (h_ref, "q_ref (reference)"),
                               _rom_handle(Patch)])
        entries = _error_panel(ax_err, s.t, q - ref, name, "q - q_ref at the nodes",
                               marker=".", ms=3)
        _legend(cells[2 * j + 1], entries)
    what = "Joint angles (deg) and tracking error q - q_ref (deg) per free joint"
    return _finish(fig, axes, s.t, _title(s, what, description))


def stimulation_figure(solution: Solution, description: str = "") -> Any:
    """Figure of ``stimulation.png``: u (0..1) per group as steps, one panel per joint,
    the device's mA (or us) on the right axis."""
    s = solution
    u_ext = np.vstack([s.u, s.u[-1:]])  # u[N-1] repeated at t_N so the last step shows
    fig, axes, _, top = _group_panels(s, u_ext, ylabel="u (0..1)", step="post", t=s.t,
                                      device=s.device, device_axis=True, peak_values=s.u)
    what = (f"Stimulation intensity u per muscle group, held per {1e3 * s.dt:.0f} ms "
            f"interval{_scale_note(top)}")
    return _finish(fig, axes, s.t, _title(s, what, description))


def activations_figure(solution: Solution, description: str = "") -> Any:
    """Figure of ``activations.png``: a (0..1) per group at the nodes, one panel per
    joint."""
    s = solution
    fig, axes, _, top = _group_panels(s, s.a, ylabel="activation (0..1)", step=None, t=s.t)
    what = f"Muscle activation a per group (1 = full activation){_scale_note(top)}"
    return _finish(fig, axes, s.t, _title(s, what, description))


def net_torque(solution: Solution) -> np.ndarray | None:
    """(N+1, nq) N m, muscle + passive + seat + gravity torque at the nodes (the inertial
    and Coriolis terms D(q) qdd + C(q, qd) qd); None without ``tau_gravity``."""
    s = solution
    if np.size(s.tau_gravity) == 0 or np.shape(s.tau_gravity) != np.shape(s.tau_muscle):
        return None
    return s.tau_muscle + s.tau_passive + s.tau_seat + s.tau_gravity


def torques_figure(solution: Solution, description: str = "") -> Any:
    """Figure of ``torques.png``: per free joint, the muscle, passive, seat and gravity
    torques and the net torque (N m) at the nodes."""
    s = solution
    fig, axes, cells = _layout([2.2] * len(s.joint_names))
    net = net_torque(s)
    for j, (ax, name) in enumerate(zip(axes, s.joint_names, strict=True)):
        ax.axhline(0.0, color="0.6", lw=0.8)
        entries = [
            (ax.plot(s.t, s.tau_muscle[:, j], color="tab:blue", lw=1.5)[0],
             "muscle (stimulated groups)"),
            (ax.plot(s.t, s.tau_passive[:, j], color="tab:green", lw=1.2)[0],
             "passive (tissues, joint limits)"),
            (ax.plot(s.t, s.tau_seat[:, j], color="tab:brown", lw=1.2)[0],
             "seat contact"),
        ]
        if net is not None:
            entries.append((ax.plot(s.t, s.tau_gravity[:, j], color="tab:purple", lw=1.2)[0],
                            "gravity"))
            entries.append((ax.plot(s.t, net[:, j], color="k", lw=1.6, ls="--")[0],
                            "net = muscle + passive + seat + gravity\n"
                            "(= inertial + Coriolis, D qdd + C qd)"))
        else:
            total = s.tau_muscle + s.tau_passive + s.tau_seat
            entries.append((ax.plot(s.t, total[:, j], color="k", lw=1.6, ls="--")[0],
                            "muscle + passive + seat\n(gravity unknown: not included)"))
        ax.set_ylabel("torque (N m)")
        plus = _PLUS_DIRECTION.get(name, "+q")
        ax.set_title(f"{joint_label(name)} (> 0: toward {plus})", fontsize=9, loc="left")
        if j == 0:
            _legend(cells[0], entries)
    if net is not None:
        what = ("Joint torques (N m): muscle, passive, seat, gravity and the net torque "
                "(their sum = D qdd + C qd)")
    else:
        what = ("Joint torques (N m): muscle, passive, seat and their sum "
                "(gravity and inertia not included: no tau_gravity)")
    return _finish(fig, axes, s.t, _title(s, what, description))


def plot_angles(solution: Solution, path: str | Path, description: str = "") -> Path:
    """Write ``angles.png`` (see :func:`angles_figure`); returns the path."""
    return _save(angles_figure(solution, description), path)


def plot_stimulation(solution: Solution, path: str | Path, description: str = "") -> Path:
    """Write ``stimulation.png`` (see :func:`stimulation_figure`); returns the path."""
    return _save(stimulation_figure(solution, description), path)


def plot_activations(solution: Solution, path: str | Path, description: str = "") -> Path:
    """Write ``activations.png`` (see :func:`activations_figure`); returns the path."""
    return _save(activations_figure(solution, description), path)


def plot_torques(solution: Solution, path: str | Path, description: str = "") -> Path:
    """Write ``torques.png`` (see :func:`torques_figure`); returns the path."""
    return _save(torques_figure(solution, description), path)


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
    "ERROR_SCALES_DEG",
    "GROUP_COLOURS",
    "GROUP_LABELS",
    "PLOT_NAMES",
    "activations_figure",
    "angles_figure",
    "device_scale",
    "error_half_range",
    "group_colour",
    "group_label",
    "joint_label",
    "net_torque",
    "plot_activations",
    "plot_angles",
    "plot_solution",
    "plot_stimulation",
    "plot_torques",
    "stimulation_figure",
    "torques_figure",
    "wrap_title",
]
