"""The static reachability check as text, JSON and a plot (:mod:`emsmpc.ocp.reachability`).

    report = check_reachability(problems.k1())
    print(reachability_text(report))
    write_reachability_json(report, "out/reachability.json")
    plot_reachability(report, "out/reachability.png")     # needs matplotlib (extra "plots")
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from emsmpc.models.muscle import muscle_group
from emsmpc.ocp.reachability import (
    NEED_TOLERANCE,
    SEAT_PENETRATION_LIMIT,
    SEAT_RULES,
    JointReachability,
    ReachabilityReport,
)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], left: set[int]) -> str:
    """Columns in ``left`` left-aligned (text), the others right-aligned (numbers)."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]

    def fmt(cells: Sequence[str]) -> str:
        return "  ".join(
            c.ljust(w) if i in left else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    sep = "  ".join("-" * w for w in widths)
    return "\n".join([fmt(header), sep, *(fmt(r) for r in rows)])


def _percent(margin: float) -> str:
    return "-inf" if margin == -math.inf else f"{100.0 * margin:.1f}"


def _verdict(j: JointReachability) -> str:
    if j.reachable:
        return "ok"
    if j.worst_margin_nominal >= 0:
        return "UNREACHABLE (plant; ok at nominal)"
    return "UNREACHABLE"


def _groups_needed(j: JointReachability) -> str:
    if abs(j.tau_required) <= NEED_TOLERANCE:
        return "-"
    want = +1 if j.tau_required > 0 else -1
    names = [g for g in j.groups if muscle_group(g).sign == want]
    return ", ".join(names) if names else "none stimulated"


def reachability_text(report: ReachabilityReport) -> str:
    """The check as plain text: a header, one row per free joint, the verdict.

    Columns: worst margin % at the checked strength (and at nominal strength, over the
    period), time s and angle deg of the worst sample, the muscles' need N m (signed,
    + in the +q direction) and the capacity N m in that direction (checked strength and
    nominal), the groups that would have to supply it, and the verdict.
    """
    pct = 100.0 * (1.0 - report.strength_scale)
    strength = (
        "nominal" if report.strength_scale == 1.0
        else f"x{report.strength_scale:g} ({pct:.0f} % weaker)" if report.strength_scale < 1
        else f"x{report.strength_scale:g}"
    )
    lines = [
        f"Reachability check: {report.description}",
        f"subject {report.subject or '(default)'}; checked strength {strength}; "
        f"one period {report.duration:g} s sampled every {report.resolution:g} s",
        f"seat: {SEAT_RULES[report.seat_rule]}",
        "need = inverse dynamics of the reference - passive moment - seat; capacity = "
        "the stimulated groups pushing that way at full activation, T_max_fes f_l(q) f_v(qd)",
        "",
    ]
    rows = []
    for j in report.joints:
        rows.append([
            j.joint,
            _percent(j.worst_margin),
            _percent(j.worst_margin_nominal),
            f"{j.time:.2f}",
            f"{j.q_deg:.1f}",
            f"{j.tau_required:+.1f}",
            f"{j.capacity:.1f}",
            f"{j.capacity_nominal:.1f}",
            _groups_needed(j),
            _verdict(j),
        ])
    header = ["joint", "margin_%", "nominal_%", "t_s", "angle_deg", "need_Nm", "capacity_Nm",
              "cap_nominal_Nm", "groups", "verdict"]
    lines.append(_table(header, rows, left={0, 8, 9}))
    if report.seat_rule == "support":
        s = report.series
        hip = report.joint_names.index("hip_flexion")
        lines.append("")
        lines.append(
            f"seat: carries up to {float(np.max(s.seat_support[:, hip], initial=0.0)):.1f} N m "
            f"of hip flexion ({float(np.max(s.seat_force, initial=0.0)):.0f} N); "
            f"the thigh goes at most {1e3 * report.max_seat_penetration:.1f} mm deeper "
            f"into the seat than at rest (limit {1e3 * SEAT_PENETRATION_LIMIT:.0f} mm)"
            + (": the reference drives the thigh INTO THE SEAT" if report.thigh_into_seat
               else "")
        )
    lines.append("")
    if report.reachable:
        lines.append("verdict: reachable")
    else:
        bad = [j.joint for j in report.joints if not j.reachable]
        why = []
        if bad:
            why.append("beyond capacity at " + ", ".join(bad))
        if report.thigh_into_seat:
            why.append("thigh driven into the seat")
        lines.append("verdict: NOT reachable (" + "; ".join(why) + ")")
    return "\n".join(lines)


def write_reachability_json(
    report: ReachabilityReport, path: str | Path, *, series: bool = True
) -> Path:
    """Write :meth:`ReachabilityReport.to_dict` to ``path`` (parents created); returns it.

    Infinite margins (a need with no capacity) are written as null.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report.to_dict(series=series), indent=1) + "\n")
    return path


def _spans(mask: np.ndarray, t: np.ndarray, half: float) -> list[tuple[float, float]]:
    """Time intervals (s) where ``mask`` holds, each sample widened by ``half`` s."""
    out: list[tuple[float, float]] = []
    k = 0
    while k < mask.size:
        if mask[k]:
            start = k
            while k + 1 < mask.size and mask[k + 1]:
                k += 1
            out.append((t[start] - half, t[k] + half))
        k += 1
    return out


def plot_reachability(report: ReachabilityReport, path: str | Path) -> Path:
    """Write a PNG: per free joint, the need |tau_req| and the capacity (nominal and
    checked strength) vs time, N m and s, shaded where the need exceeds the capacity.

    Needs matplotlib (``pip install "emsmpc[plots]"``); raises ModuleNotFoundError with
    that hint if it is missing. Uses matplotlib's object API with the Agg canvas, so it
    never touches pyplot's global state or needs a display. Returns the path.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Patch
    except ImportError as exc:
        raise ModuleNotFoundError(
            "plot_reachability needs matplotlib, an optional extra: "
            'pip install "emsmpc[plots]" (or pip install matplotlib)'
        ) from exc

    s = report.series
    n = len(report.joints)
    fig = Figure(figsize=(9.0, 1.0 + 2.1 * n), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    half = 0.5 * report.resolution
    scale = report.strength_scale
    for j, (ax, jr) in enumerate(zip(axes, report.joints, strict=True)):
        need = np.abs(s.tau_required[:, j])
        for t0, t1 in _spans(s.margin_nominal[:, j] < 0, s.t, half):
            ax.axvspan(t0, t1, color="tab:red", alpha=0.35, lw=0)
        for t0, t1 in _spans((s.margin[:, j] < 0) & (s.margin_nominal[:, j] >= 0), s.t, half):
            ax.axvspan(t0, t1, color="tab:red", alpha=0.15, lw=0)
        seat = np.abs(s.seat_support[:, j])
        if np.any(seat > 1e-6):
            ax.plot(s.t, seat, color="0.45", lw=1.0, ls=":", label="|torque| the seat supplies")
        ax.plot(s.t, need, color="k", lw=1.6, label="muscle need |tau_req|")
        ax.plot(s.t, s.capacity_nominal[:, j], color="tab:blue", lw=1.2, ls="--",
                label="capacity in the need's direction, nominal")
        ax.plot(s.t, s.capacity[:, j], color="tab:blue", lw=1.4,
                label=f"capacity in the need's direction, x{scale:g} (checked)")
        if jr.worst_margin < 1.0:
            ax.plot([jr.time], [abs(jr.tau_required)], "o", color="tab:red", ms=5,
                    label="worst point")
        verdict = "ok" if jr.reachable else "UNREACHABLE"
        ax.set_title(
            f"{jr.joint}: worst margin {_percent(jr.worst_margin)} % at t = {jr.time:.2f} s, "
            f"{jr.q_deg:.1f} deg ({verdict})",
            fontsize=9, loc="left",
        )
        ax.set_ylabel("torque (N m)")
        top = max(float(np.max(a, initial=0.0)) for a in (need, seat, s.capacity_nominal[:, j]))
        ax.set_ylim(0.0, 1.08 * top if top > 0 else 1.0)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(float(s.t[0]), float(s.t[-1]) if s.t.size > 1 else 1.0)
    legend: dict[str, object] = {}
    for ax in axes:  # every distinct entry once (the seat line is on some panels only)
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(lab, h)
    legend["unreachable (nominal strength too)"] = Patch(color="tab:red", alpha=0.35, lw=0)
    legend[f"unreachable at x{scale:g} only"] = Patch(color="tab:red", alpha=0.15, lw=0)
    fig.legend(list(legend.values()), list(legend), loc="outside lower center", ncols=3,
               fontsize=8)
    fig.suptitle(
        f"{report.problem}: {'reachable' if report.reachable else 'NOT reachable'} "
        f"(need vs. capacity in the need's direction)",
        fontsize=10,
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
