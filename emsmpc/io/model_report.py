"""Plain-text tables describing a :class:`LowerLimb`: segments, DH table, frame poses, D(q)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from emsmpc.models.lower_limb import LowerLimb
from emsmpc.models.muscle import default_muscle_parameters, muscle_group
from emsmpc.models.subject import JOINT_NAMES, Subject


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join([line, sep, *body])


def segment_table(leg: LowerLimb) -> str:
    """Segments: mass (kg), length (m), COM from the proximal joint (m), inertias (kg m^2)."""
    rows = []
    for seg in leg.segments.values():
        I_long, I_sag, I_trans = seg.inertia
        rows.append([
            seg.name, f"{seg.mass:.3f}", f"{seg.length:.4f}", f"{seg.com:.4f}",
            f"{I_long:.5f}", f"{I_sag:.5f}", f"{I_trans:.5f}", seg.source,
        ])
    header = ["segment", "mass_kg", "length_m", "com_m", "I_long_kgm2", "I_sag_kgm2",
              "I_trans_kgm2", "source"]
    notes = (
        "length: joint to joint (foot: ankle to toe tip); com: from the proximal joint along "
        "the segment axis;\ninertias about the COM: I_long about the long axis (link x), "
        "I_sag about the sagittal axis (link y),\nI_trans about the medio-lateral flexion "
        "axis (link z)."
    )
    return _table(header, rows) + "\n" + notes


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
    return _table(header, rows) + "\nCorrections to the printed Table 2:\n" + "\n".join(
        f"  - {n}" for n in notes
    )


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
    """Everything ``emsmpc model`` prints."""
    q_deg = ", ".join(f"{v:.1f}" for v in np.degrees(q))
    s = leg.subject
    parts = [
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
