"""Plain-text tables describing a :class:`LowerLimb`: segments, DH table, the anatomical
motion of each coordinate (measured from the forward kinematics), frame poses, D(q)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from emsmpc.io.opensim import OPENSIM_COORDINATES
from emsmpc.models.chain import KinematicChain
from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.muscle import default_muscle_parameters, muscle_group
from emsmpc.models.subject import JOINT_NAMES, Subject


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], left: bool = False) -> str:
    """Columns padded to their widest cell; cells right-aligned (``left``: left-aligned)."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join((c.ljust(w) if left else c.rjust(w)) for c, w in zip(r, widths, strict=True))
            for r in rows]
    return "\n".join([line.rstrip(), sep, *(b.rstrip() for b in body)])


#: Words for the {0} axes, (+ direction, - direction): x0 up the trunk, y0 lateral (right
#: leg), z0 anterior. The pelvis's axes, so the same words in every posture.
_AXIS_WORDS = (("up", "down"), ("lateral", "medial"), ("anterior", "posterior"))


def direction_words(v: Sequence[float], scale: float = 1.0, floor: float = 0.05,
                    digits: int = 1, bare: bool = False) -> str:
    """A vector in {0} in anatomical words, largest component first: "7.4 lateral + 0.5 up".

    Args:
        v: (3,) vector in {0} (any unit).
        scale: factor applied to ``v`` before printing (e.g. 1e3 * pi / 180 turns m/rad
            into mm/deg).
        floor: scaled components smaller than this are left out; all of them: "0 (still)".
        digits: decimals of the numbers.
        bare: a vector along one axis is printed as the word alone ("lateral"; for unit
            axes).
    """
    w = np.asarray(v, dtype=float) * scale
    order = np.argsort(-np.abs(w))
    parts = [(abs(w[k]), _AXIS_WORDS[k][0 if w[k] > 0 else 1]) for k in order
             if abs(w[k]) >= floor]
    if not parts:
        return "0 (still)"
    if bare and len(parts) == 1:
        return parts[0][1]
    return " + ".join(f"{m:.{digits}f} {word}" for m, word in parts)


def _inertia_axes(leg: LowerLimb) -> list[str]:
    """Per segment: which link-frame axis carries I_long, I_sag, I_trans, with the axis's
    direction standing (q = 0). Long: the axis of the COM offset; trans: the one nearest
    the lateral axis y0; sag: the remaining one."""
    poses = leg.forward_kinematics(np.zeros(leg.n))
    names = [ln.name for ln in leg.chain.links]
    lines = []
    for seg in leg.segments.values():
        if seg.name not in names:
            continue
        k = names.index(seg.name) + 1
        R = np.array(poses[k - 1], dtype=float)[:3, :3]
        link = leg.chain.links[k - 1]
        j_long = int(np.argmax(np.abs(link.com)))
        rest = [j for j in range(3) if j != j_long]
        j_trans = max(rest, key=lambda j: abs(R[1, j]))
        j_sag = next(j for j in rest if j != j_trans)
        I_diag = np.diag(link.inertia_matrix)
        cells = []
        for label, j in (("I_long", j_long), ("I_sag", j_sag), ("I_trans", j_trans)):
            cells.append(f"{label} about {'xyz'[j]}{k} ({direction_words(R[:, j], bare=True)}, "
                         f"{I_diag[j]:.5f})")
        lines.append(f"  {seg.name} {{{k}}}: " + ", ".join(cells))
    return lines


def segment_table(leg: LowerLimb) -> str:
    """Segments: mass (kg), length (m), COM from the proximal joint (m), inertias (kg m^2),
    and which axis of each link frame carries which inertia in ``leg``'s chain."""
    rows = []
    for seg in leg.segments.values():
        I_long, I_sag, I_trans = seg.inertia
        rows.append([
            seg.name, f"{seg.mass:.3f}", f"{seg.length:.4f}", f"{seg.com:.4f}",
            f"{I_long:.5f}", f"{I_sag:.5f}", f"{I_trans:.5f}", seg.source,
        ])
    header = ["segment", "mass_kg", "length_m", "com_m", "I_long_kgm2", "I_sag_kgm2",
              "I_trans_kgm2", "source"]
    notes = [
        "length: joint to joint (foot: ankle to toe tip); com: from the proximal joint along "
        "the segment.",
        "Inertias about the COM: I_long about the segment's long axis, I_sag about its "
        "antero-posterior axis,",
        "I_trans about its medio-lateral (flexion) axis. The link-frame axis carrying each "
        "(its direction standing, q = 0; kg m^2):",
        *_inertia_axes(leg),
    ]
    names = [ln.name for ln in leg.chain.links]
    if "thigh" in names:
        k = names.index("thigh")
        link = leg.chain.links[k]
        if abs(link.com[2]) > abs(link.com[0]):
            notes.append(
                f"  (the thigh's frame {{{k + 1}}} sits at the knee with z{k + 1} along the "
                f"thigh, so its COM is at z{k + 1} = com - length = {link.com[2]:+.4f} m; "
                "the shank's and foot's frames keep x along the segment)"
            )
    return _table(header, rows) + "\n" + "\n".join(notes)


def dh_table(leg: LowerLimb) -> str:
    """The modified-DH table in use, in degrees and metres, with the correction notes."""
    rows = []
    chain = leg.chain
    for i, j in enumerate((*chain.joints, chain.tip), start=1):
        is_joint = i <= chain.n
        theta = (
            f"{'-' if j.sign < 0 else ''}q{i} {j.theta_offset * 180 / math.pi:+.0f}"
            if is_joint else f"{j.theta_offset * 180 / math.pi:.0f}"
        )
        rom = (
            f"[{math.degrees(j.q_min):.0f}, {math.degrees(j.q_max):.0f}]" if is_joint else "-"
        )
        rows.append([str(i), j.name, f"{math.degrees(j.alpha):.0f}", f"{j.a:.4f}", f"{j.d:.4f}",
                     theta, rom])
    header = ["i", "joint", "alpha_{i-1}_deg", "a_{i-1}_m", "d_i_m", "theta_i_deg", "rom_deg"]
    notes = [f"base {{0}} -> row 1: {chain.base_note}"]
    notes += [f"{j.name}: {j.note}" for j in (*chain.joints, chain.tip) if j.note]
    head = "\nNotes on each row (how it departs from the paper's printed Table 2):\n"
    return _table(header, rows) + head + "\n".join(f"  - {n}" for n in notes)


#: The hip orders :func:`hip_order` recognises, by their first three joint names.
HIP_ORDERS: dict[str, tuple[str, str, str]] = {
    "isb": ("hip_flexion", "hip_abduction", "hip_rotation"),
    "paper": ("hip_rotation", "hip_abduction", "hip_flexion"),
}

_DISTAL_WORDS = {
    "knee_flexion": ("+ bends the knee (flexion)", "the knee's flexion axis (medio-lateral)"),
    "ankle_dorsiflexion": ("+ lifts the toes (dorsiflexion)",
                           "the ankle's axis (medio-lateral)"),
}
#: (what + does, the axis it turns about) per joint, for each hip order.
COORDINATE_WORDS: dict[str, dict[str, tuple[str, str]]] = {
    "isb": {
        "hip_flexion": ("+ lifts the knee forward (flexion)", "the pelvis's lateral axis"),
        "hip_abduction": ("+ moves the knee laterally (abduction)",
                          "the thigh's antero-posterior axis after flexion"),
        "hip_rotation": ("+ turns the thigh's front medially (internal rotation)",
                         "the thigh's own long axis"),
        **_DISTAL_WORDS,
    },
    "paper": {
        "hip_rotation": ("+ internal rotation (only near 90 deg flexion)",
                         "the pelvis's anterior axis (fixed in the pelvis)"),
        "hip_abduction": ("+ abduction (only near 90 deg flexion)",
                          "the pelvis's up axis x0, turned by joint 1"),
        "hip_flexion": ("+ lifts the knee forward (flexion)",
                        "the lateral axis carried by joints 1 and 2"),
        **_DISTAL_WORDS,
    },
}
#: Points whose motion the coordinate table measures (frame names or aliases).
MOTION_POINTS: tuple[str, ...] = ("knee", "ankle", "toe")
_MM_PER_DEG = 1e3 * math.pi / 180.0  # (m/rad) -> (mm/deg)


def hip_order(chain: KinematicChain) -> str | None:
    """"isb" or "paper" from the chain's first three joint names; None for another chain."""
    for name, joints in HIP_ORDERS.items():
        if chain.joint_names[:3] == joints:
            return name
    return None


@dataclass(frozen=True)
class CoordinateMotion:
    """What +1 unit of one coordinate does at a pose, measured from the forward kinematics.

    Attributes:
        joint: the coordinate (joint) name.
        axis: (3,) unit vector in {0}, the axis +q turns about (right-hand rule).
        rates: point name -> (3,) m/rad in {0}, the velocity of that point per unit
            joint rate (central difference of the forward kinematics).
    """

    joint: str
    axis: np.ndarray
    rates: dict[str, np.ndarray]


def coordinate_motions(leg: LowerLimb, q: np.ndarray,
                       points: Sequence[str] = MOTION_POINTS) -> list[CoordinateMotion]:
    """Each coordinate's axis and the motion of ``points`` per unit of it at pose ``q``.

    Args:
        leg: the model (any hip order).
        q: (n,) rad, the pose.
        points: frame names or aliases ("knee", "ankle", "toe") whose origins are tracked.

    Returns:
        One :class:`CoordinateMotion` per joint, in q order; axes are unit vectors in
        {0}, rates in m/rad in {0}.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    chain = leg.chain
    idx = [chain.frame_index(p) for p in points]
    h = 1e-6  # rad: a central difference exact to ~1e-10 m/rad

    def positions(qq: np.ndarray) -> list[np.ndarray]:
        poses = leg.forward_kinematics(qq)
        return [np.array(poses[k - 1], dtype=float)[:3, 3] for k in idx]

    poses = leg.forward_kinematics(q)
    out = []
    for i, joint in enumerate(chain.joints):
        dq = np.zeros_like(q)
        dq[i] = h
        plus, minus = positions(q + dq), positions(q - dq)
        axis = joint.sign * np.array(poses[i], dtype=float)[:3, 2]
        rates = {p: (a - b) / (2 * h) for p, a, b in zip(points, plus, minus, strict=True)}
        out.append(CoordinateMotion(joint.name, axis, rates))
    return out


def _opensim_note() -> str:
    cells = []
    for m in OPENSIM_COORDINATES:
        col = f"{m.coordinate}_r"
        rhs = col if m.sign > 0 else f"-{col}"
        if m.joint == "knee_flexion":
            rhs += " x knee_sign (+1 Rajagopal2015, -1 gait2392)"
        cells.append(f"{m.joint} = {rhs}")
    return ", ".join(cells)


def coordinate_table(leg: LowerLimb, q: np.ndarray) -> str:
    """Which anatomical motion each coordinate is, with its axis and the motion of the knee,
    ankle and toe for +1 deg measured at pose ``q`` (rad) from the forward kinematics."""
    order = hip_order(leg.chain)
    words = COORDINATE_WORDS.get(order or "", {})
    rows = []
    for m in coordinate_motions(leg, q):
        means, about = words.get(m.joint, ("-", "-"))
        rows.append([m.joint, means, about,
                     direction_words(m.axis, floor=0.02, digits=2, bare=True),
                     *(direction_words(m.rates[p], _MM_PER_DEG) for p in MOTION_POINTS)])
    header = ["joint", "+ means", "turns about", "+q axis now",
              *(f"{p} moves" for p in MOTION_POINTS)]
    q_deg = ", ".join(f"{v:.1f}" for v in np.degrees(q))
    notes = [
        f"Last four columns measured at q = ({q_deg}) deg from the forward kinematics: the "
        "axis +q turns about (right-hand rule) and",
        "how far each point moves per +1 deg (mm; a central difference), in the pelvis's axes {0}: "
        "up = +x0 (along the trunk), lateral = +y0, anterior = +z0",
        "(the same words in every posture; lying supine, 'up' points to the head).",
    ]
    if order == "isb":
        notes += [
            "Hip order: ISB / OpenSim, flexion, then abduction, then internal rotation (the "
            "femur is Ry(flexion) Rz(-abduction) Rx(rotation) in {0}),",
            "so each coordinate is the same anatomical motion seated, standing and supine. "
            "OpenSim's hip_r (gait2392, Rajagopal2015) turns in the same sequence:",
            "  " + _opensim_note(),
            "  (emsmpc.io.opensim.OPENSIM_COORDINATES; the _l columns map with the same "
            "signs).",
        ]
    elif order == "paper":
        notes += [
            "Hip order: the paper's Table 2, rotation, then abduction, then flexion. FOR "
            "COMPARISON ONLY: its first two hip axes are fixed in the pelvis,",
            "so hip_rotation and hip_abduction mean internal rotation and abduction only "
            "near 90 deg of hip flexion (seated); with the hip straight",
            "(standing, supine) hip_rotation swings the knee sideways and hip_abduction "
            "spins the thigh. The model, the muscles, the problems and",
            "OpenSim files use the ISB order (emsmpc model without --hip-order).",
        ]
    return _table(header, rows, left=True) + "\n" + "\n".join(notes)


def _vec(v: np.ndarray) -> str:
    # + 0.0 turns the -0.0 of rounding noise into 0.0
    return "(" + ", ".join(f"{x + 0.0:+.4f}" for x in np.round(v, 4)) + ")"


def frame_table(leg: LowerLimb, q: np.ndarray) -> str:
    """Origin (m) and axes of every frame {1}..{n+1} in {0} at pose ``q`` (rad)."""
    poses = leg.forward_kinematics(q)
    rows = []
    for k, name in enumerate(leg.frame_names, start=1):
        T = np.array(poses[k - 1], dtype=float)
        rows.append([f"{{{k}}}", name, _vec(T[:3, 3]), _vec(T[:3, 0]), _vec(T[:3, 2])])
    return _table(["frame", "name", "origin_m", "x_axis", "z_axis"], rows) + (
        "\n{0}: x0 up the trunk, y0 to the right (lateral), z0 anterior; "
        "origin at the pelvis centre."
    )


def muscle_table(subject: Subject | None = None) -> str:
    """The ten muscle groups with the subject's parameters (defaults scaled to its mass
    and height, then its file's overrides), electrodes and sources."""
    params = subject.muscle_parameters() if subject is not None else default_muscle_parameters()
    electrodes = subject.electrodes if subject is not None else None
    rows = []
    for p in params.values():
        group = muscle_group(p.name)
        source = "Anderson 2007 T3" if p.c4 is not None else "placeholder [U]"
        if electrodes is not None:
            source += "; electrode" if p.name in electrodes else "; no electrode"
        rows.append([
            p.name, JOINT_NAMES[group.joint], f"{group.sign:+d}", f"{p.T_max_able:.1f}",
            f"{p.T_max_able * p.fes_fraction:.1f}", f"{p.u_thr:.3f}", f"{p.u_sat:.3f}",
            f"{p.tau_act:.2f}", f"{p.tau_deact:.2f}", source,
        ])
    header = ["group", "joint", "sign", "T_max_able_Nm", "T_max_fes_Nm", "u_thr", "u_sat",
              "tau_act_s", "tau_deact_s", "T_max source"]
    notes = (
        "T_max_able: Anderson's values are for 75 kg x 1.75 m and scale with mass x height. "
        "T_max_fes = T_max_able x fes_fraction (0.45, Riener & Fuhr-style [T/U]); u_thr/u_sat: "
        "Veltink 1992 via cocofest, 20/60 mA\non a 0-130 mA RehaStim2 [T]; tau_act/tau_deact: "
        "engineering default inside the FES range 0.03-0.26 s [U]."
    )
    return _table(header, rows) + "\n" + notes


def mass_matrix_table(leg: LowerLimb, q: np.ndarray) -> str:
    D = np.array(leg.mass_matrix(q), dtype=float)
    names = [n[:12] for n in leg.joint_names]
    rows = [[names[i]] + [f"{v + 0.0:+.5f}" for v in np.round(D[i], 5)] for i in range(leg.n)]
    return _table(["D_kgm2", *names], rows)


def model_report(leg: LowerLimb, q: np.ndarray) -> str:
    """Everything ``emsmpc model`` prints, for ``leg`` at pose ``q`` ((n,) rad, in the
    order of ``leg.joint_names``)."""
    q_deg = ", ".join(f"{v:.1f}" for v in np.degrees(q))
    s = leg.subject
    banner = []
    if hip_order(leg.chain) == "paper":
        banner = [
            "HIP ORDER: the paper's Table 2 (rotation, abduction, flexion), FOR COMPARISON "
            "ONLY; q = (" + ", ".join(leg.joint_names) + ").",
            "The model, the muscles and the problems use the ISB / OpenSim order (hip "
            "flexion, abduction, rotation).",
            "",
        ]
    parts = [
        *banner,
        f"Subject {s.name}: {s.mass:.1f} kg, {s.height:.3f} m, {s.sex}"
        + (f" ({s.source})" if s.source else "")
        + f"; posture {leg.posture.value}, gravity in {{0}} = {tuple(leg.gravity.tolist())} m/s^2",
        "",
        "Segments",
        segment_table(leg),
        "",
        "Modified DH table (Craig): T_{i-1,i} = RotX(alpha_{i-1}) TransX(a_{i-1}) "
        "RotZ(theta_i) TransZ(d_i)",
        dh_table(leg),
        "",
        "Which motion each coordinate is",
        coordinate_table(leg, q),
        "",
        f"Frame poses at q = ({q_deg}) deg",
        frame_table(leg, q),
        "",
        "Mass matrix D(q) at that pose",
        mass_matrix_table(leg, q),
        "",
        "Muscle groups",
        muscle_table(s),
        "",
        f"Functions built in {leg.build_time_s * 1e3:.0f} ms",
    ]
    return "\n".join(parts)
