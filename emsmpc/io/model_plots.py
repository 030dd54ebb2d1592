"""Figure of the hip's coordinates: the leg at +20 deg of each, seated and standing.

One 3-D panel (orthographic, equal aspect, metres) per posture and coordinate: the
stick figure trunk-pelvis-hip-knee-ankle-toe in its base pose (grey) and with one hip
coordinate moved by ``step_deg`` (colour), the paths of the knee and the toe while it
moves (dotted), and the axis +q turns about (right-hand rule, an arrow at the hip).
Rows: seated (hip and knee at 90 deg), standing, and (``paper_row``) standing with the
paper's Table 2 hip order, for comparison. Axes are the pelvis's: lateral (+y0),
anterior (+z0), up (+x0). Each panel's title says how far the knee and the toe moved.

Needs matplotlib, an optional extra (``pip install -e ".[plots]"``); the Agg canvas, no
pyplot state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.errors import ConfigError
from emsmpc.io.model_report import direction_words, hip_order
from emsmpc.models.chain import paper_leg5_chain
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.posture import Posture
from emsmpc.models.subject import Subject

#: The hip coordinates drawn, one column each (joint names of both hip orders).
HIP_COORDINATES: tuple[str, ...] = ("hip_flexion", "hip_abduction", "hip_rotation")
_LABELS = {"hip_flexion": "flexion", "hip_abduction": "abduction",
           "hip_rotation": "internal rotation"}
_COLOURS = {"hip_flexion": "tab:blue", "hip_abduction": "tab:orange",
            "hip_rotation": "tab:green"}
_BASE = "0.6"
_PANEL_IN = (4.8, 4.4)  # inches per panel (width, height)
_DPI = 100
_TRUNK_M = 0.25  # drawn length of the trunk stub above the pelvis centre
_AXIS_M = 0.2  # drawn length of the +q axis arrow
_POINTS = ("knee", "ankle", "toe")
_HEAD_IN = 0.7  # inches above the rows for the figure's caption
_ELEV_DEG, _AZIM_DEG = 22.0, 50.0  # the camera: above, in front of and lateral to the leg


def _matplotlib() -> tuple[Any, Any]:
    """(Figure, FigureCanvasAgg) with the 3-D projection registered, or
    ModuleNotFoundError naming the extra."""
    try:
        import mpl_toolkits.mplot3d  # noqa: F401  (registers projection="3d")
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise ModuleNotFoundError(
            "the hip-coordinates figure needs matplotlib, an optional extra: "
            'pip install -e ".[plots]" (or pip install matplotlib)'
        ) from exc
    return Figure, FigureCanvasAgg


@dataclass(frozen=True)
class HipPanel:
    """One panel's poses.

    Attributes:
        title: the row's label ("seated", "standing", ...).
        joint: the coordinate moved.
        q_base: (n,) rad, the base pose (in ``leg``'s joint order).
        q_moved: (n,) rad, the base pose with ``joint`` moved by the step.
        leg: the model the poses belong to (its hip order).
    """

    title: str
    joint: str
    q_base: np.ndarray
    q_moved: np.ndarray
    leg: LowerLimb


def _base_q(leg: LowerLimb, posture: Posture) -> np.ndarray:
    """The posture's default pose in ``leg``'s joint order (rad)."""
    q = dict(zip(("hip_flexion", "hip_abduction", "hip_rotation", "knee_flexion",
                  "ankle_dorsiflexion"), posture.default_q, strict=True))
    return np.array([q[name] for name in leg.joint_names])


def hip_panels(subject: Subject | None = None, step_deg: float = 20.0,
               paper_row: bool = True) -> list[list[HipPanel]]:
    """The figure's panels: rows (seated, standing[, standing in the paper's order]) of
    one panel per hip coordinate moved by ``step_deg`` (deg) from the posture's pose."""
    if not (math.isfinite(step_deg) and 0.0 < abs(step_deg) <= 90.0):
        raise ConfigError(f"step_deg must be non-zero and within [-90, 90] deg, got {step_deg!r}")
    isb = LowerLimb(subject)
    rows: list[tuple[str, LowerLimb, Posture]] = [
        ("seated", isb, Posture.SEATED), ("standing", isb, Posture.STANDING)]
    if paper_row:
        s = isb.subject
        paper = LowerLimb(s, chain=paper_leg5_chain(s.segments(), s.hip_half_width_m))
        rows.append(("standing, the paper's Table 2 order (comparison only)", paper,
                     Posture.STANDING))
    out = []
    for title, leg, posture in rows:
        q0 = _base_q(leg, posture)
        panels = []
        for joint in HIP_COORDINATES:
            q1 = q0.copy()
            q1[leg.joint_names.index(joint)] += math.radians(step_deg)
            panels.append(HipPanel(title, joint, q0, q1, leg))
        out.append(panels)
    return out


def stick_points(leg: LowerLimb, q: np.ndarray) -> dict[str, np.ndarray]:
    """(3,) m positions in {0} of the figure's points at pose ``q`` (rad): "trunk" (top of
    the drawn trunk), "pelvis" (centre), "left_hip", "hip", "knee", "ankle", "toe"."""
    poses = leg.forward_kinematics(np.asarray(q, dtype=float))
    chain = leg.chain
    hip = chain.base_matrix[:3, 3]
    pts = {"trunk": np.array([_TRUNK_M, 0.0, 0.0]), "pelvis": np.zeros(3),
           "left_hip": hip * np.array([1.0, -1.0, 1.0]), "hip": hip.copy()}
    for name in _POINTS:
        pts[name] = np.array(poses[chain.frame_index(name) - 1], dtype=float)[:3, 3]
    return pts


def _display(p: np.ndarray) -> tuple[float, float, float]:
    """{0} (up, lateral, anterior) -> the plot's right-handed (lateral, anterior, up)."""
    return float(p[1]), float(p[2]), float(p[0])


def _polyline(pts: dict[str, np.ndarray], names: Sequence[str]) -> tuple[list, list, list]:
    xs, ys, zs = zip(*(_display(pts[n]) for n in names), strict=True)
    return list(xs), list(ys), list(zs)


_SKELETON = (("trunk", "pelvis"), ("left_hip", "pelvis", "hip"), ("hip", "knee", "ankle", "toe"))


def _draw_panel(ax: Any, panel: HipPanel, step_deg: float) -> None:
    leg, colour = panel.leg, _COLOURS[panel.joint]
    base, moved = stick_points(leg, panel.q_base), stick_points(leg, panel.q_moved)
    # paths of the knee and the toe while the coordinate moves
    i = leg.joint_names.index(panel.joint)
    path: dict[str, list[np.ndarray]] = {"knee": [], "toe": []}
    for s in np.linspace(0.0, 1.0, 21):
        q = panel.q_base.copy()
        q[i] = panel.q_base[i] + s * (panel.q_moved[i] - panel.q_base[i])
        pts = stick_points(leg, q)
        for name, ps in path.items():
            ps.append(pts[name])
    limits = _limits([*base.values(), *moved.values()])
    floor = limits[2][0]
    leg_names = ("hip", "knee", "ankle", "toe")
    # shadows on the floor (the horizontal plane): the top view
    for pts, c in ((base, _BASE), (moved, colour)):
        xs, ys, _ = _polyline(pts, leg_names)
        ax.plot(xs, ys, [floor] * len(xs), color=c, lw=2.0, alpha=0.45)
    for names in _SKELETON:
        ax.plot(*_polyline(base, names), color=_BASE, lw=2.5, marker="o", ms=3)
    ax.plot(*_polyline(moved, leg_names), color=colour, lw=3, marker="o", ms=4)
    for ps in path.values():
        ax.plot(*zip(*(_display(p) for p in ps), strict=True), color=colour, lw=1.2, ls=":")
    # the axis +q turns about (right-hand rule), at the hip
    T = np.array(leg.forward_kinematics(panel.q_base)[i], dtype=float)
    axis = leg.chain.joints[i].sign * T[:3, 2]
    hx, hy, hz = _display(base["hip"])
    ax.quiver(hx, hy, hz, *_display(axis * _AXIS_M), color="k", lw=1.5,
              arrow_length_ratio=0.25)
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_zlim(*limits[2])
    ax.set_box_aspect((1.0, 1.0, 1.0), zoom=1.1)
    ax.set_proj_type("ortho")
    ax.view_init(elev=_ELEV_DEG, azim=_AZIM_DEG)
    ax.set_xlabel("lateral (m)", fontsize=8, labelpad=-4)
    ax.set_ylabel("anterior (m)", fontsize=8, labelpad=-4)
    ax.set_zlabel("up (m)", fontsize=8, labelpad=-4)
    ax.tick_params(labelsize=6, pad=-2)
    name = panel.joint if hip_order(leg.chain) == "paper" else _LABELS[panel.joint]
    ax.set_title(f"{name} {step_deg:+.0f} deg\n{_moved_words('knee', base, moved)}\n"
                 f"{_moved_words('toe', base, moved)}", fontsize=9, color=colour, pad=-6)


def _moved_words(point: str, base: dict[str, np.ndarray], moved: dict[str, np.ndarray]) -> str:
    """ "knee moves 14.5 lateral + 2.6 up cm" or "knee stays put" (under 5 mm)."""
    words = direction_words(moved[point] - base[point], scale=100.0, floor=0.5)
    if words == "0 (still)":
        return f"{point} stays put"
    return f"{point} moves {words} cm"


def _limits(points: Sequence[np.ndarray]) -> np.ndarray:
    """(3, 2) display limits: an equal-sided cube around ``points`` ((3,) m in {0})."""
    arr = np.array([_display(p) for p in points])
    lo, hi = arr.min(axis=0), arr.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 + 0.04
    return np.stack([centre - half, centre + half], axis=1)


def hip_coordinates_figure(subject: Subject | None = None, step_deg: float = 20.0,
                           paper_row: bool = True) -> Any:
    """The figure of :func:`plot_hip_coordinates` (a matplotlib Figure, Agg canvas)."""
    Figure, FigureCanvasAgg = _matplotlib()
    panels = hip_panels(subject, step_deg, paper_row)
    n_rows, n_cols = len(panels), len(HIP_COORDINATES)
    fig = Figure(figsize=(_PANEL_IN[0] * n_cols, _PANEL_IN[1] * n_rows + _HEAD_IN), dpi=_DPI)
    FigureCanvasAgg(fig)
    caption, *subfigs = fig.subfigures(n_rows + 1, 1,
                                       height_ratios=[_HEAD_IN] + [_PANEL_IN[1]] * n_rows)
    caption.text(
        0.5, 0.5,
        f"The hip's coordinates, each moved {step_deg:+.0f} deg: grey the base pose, colour "
        "the moved leg, dotted the knee's and the toe's paths,\nfaint the leg's shadow on "
        "the floor (top view), black arrow the axis +q turns about (right-hand rule). The "
        "pelvis's axes, metres, equal aspect.", ha="center", va="center", fontsize=11)
    for row, sub in zip(panels, subfigs, strict=True):
        q_deg = ", ".join(f"{v:.0f}" for v in np.degrees(row[0].q_base))
        sub.text(0.01, 0.98, f"{row[0].title}: q = ({q_deg}) deg = "
                 f"({', '.join(row[0].leg.joint_names)})", fontsize=11, weight="bold",
                 ha="left", va="top")
        for c, panel in enumerate(row):
            ax = sub.add_subplot(1, n_cols, c + 1, projection="3d")
            _draw_panel(ax, panel, step_deg)
        sub.subplots_adjust(left=0.0, right=1.0, bottom=0.04, top=0.82, wspace=0.0)
    return fig


def plot_hip_coordinates(path: str | Path, subject: Subject | None = None, *,
                         step_deg: float = 20.0, paper_row: bool = True) -> Path:
    """Write the hip-coordinates figure (module docstring) as a PNG.

    Args:
        path: the .png file to write (its directory is created).
        subject: anthropometry; default the 75 kg, 1.75 m male.
        step_deg: deg, how far each coordinate is moved from the posture's pose.
        paper_row: also draw the paper's Table 2 hip order, standing.

    Returns:
        The path written. ConfigError for a path not ending in .png or a bad step;
        ModuleNotFoundError without matplotlib.
    """
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ConfigError(f"the hip-coordinates figure is a .png file, got {str(path)!r}")
    fig = hip_coordinates_figure(subject, step_deg, paper_row)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=_DPI)
    return out
