"""The kinematic chain as data: a modified Denavit-Hartenberg table plus link inertias.

Convention (Craig, modified DH): the transform from frame {i-1} to frame {i} is

    T_{i-1,i} = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i) TransZ(d_i),
    theta_i   = sign_i * q_i + theta_offset_i,

so joint i turns about z_i, the z axis of frame {i} through its origin p_i.
Frame {0} is fixed to the pelvis; a constant ``base`` transform (the hip
offset) sits between {0} and the first DH row. Link i is the body carried by
frame {i}; its centre of mass and inertia are given in frame {i}.

The chain is inert data: :func:`leg5_chain` is the leg with its hip in the ISB /
OpenSim order (flexion, abduction, rotation), :func:`paper_leg5_chain` the seed
paper's Table 2 order with its corrections (each documented where it is made,
``docs/problems.md``), and :mod:`emsmpc.models.kinematics` turns any such chain into CasADi
expressions, so another joint order needs no code change.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from emsmpc.errors import ModelError
from emsmpc.models.anthropometry import Segment


@dataclass(frozen=True)
class DHRow:
    """One row of a modified-DH table (angles in rad, lengths in m).

    Attributes:
        name: joint name (for the fixed end-effector row: the frame name).
        alpha: alpha_{i-1}, rad, twist about x_{i-1}.
        a: a_{i-1}, m, distance along x_{i-1}.
        d: d_i, m, offset along z_i.
        theta_offset: rad, added to sign * q.
        sign: +1 or -1; theta_i = sign * q_i + theta_offset.
        q_min, q_max: joint range of motion, rad (ignored for a fixed row).
        note: why this row differs from the printed table, if it does.
    """

    name: str
    alpha: float
    a: float
    d: float
    theta_offset: float
    sign: int = 1
    q_min: float = -math.pi
    q_max: float = math.pi
    note: str = ""

    def __post_init__(self) -> None:
        if self.sign not in (1, -1):
            raise ModelError(f"DH row {self.name!r}: sign must be +1 or -1, got {self.sign!r}")
        for fname in ("alpha", "a", "d", "theta_offset", "q_min", "q_max"):
            val = getattr(self, fname)
            if not math.isfinite(val):
                raise ModelError(f"DH row {self.name!r}: {fname} must be finite, got {val!r}")
        if not self.q_min < self.q_max:
            raise ModelError(
                f"DH row {self.name!r}: range of motion must have q_min < q_max, got "
                f"[{math.degrees(self.q_min):.1f}, {math.degrees(self.q_max):.1f}] deg"
            )


@dataclass(frozen=True)
class LinkInertia:
    """Inertial parameters of the body carried by one frame.

    Attributes:
        name: link name (used in the URDF).
        mass: kg (0 for a virtual link between coincident joint axes).
        com: (3,) m, centre of mass in the link frame.
        inertia: (3, 3) kg m^2, about the centre of mass, in link-frame axes.
        source: where the numbers come from.
    """

    name: str
    mass: float
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[tuple[float, float, float], ...] = ((0.0,) * 3,) * 3
    source: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mass) and self.mass >= 0.0):
            raise ModelError(f"link {self.name!r}: mass must be >= 0 kg, got {self.mass!r}")
        I = np.asarray(self.inertia, dtype=float)
        if I.shape != (3, 3) or not np.allclose(I, I.T):
            raise ModelError(f"link {self.name!r}: inertia must be a symmetric 3x3, got {I!r}")
        if np.linalg.eigvalsh(I).min() < -1e-12:
            raise ModelError(f"link {self.name!r}: inertia must be positive semidefinite")

    @property
    def inertia_matrix(self) -> np.ndarray:
        """(3, 3) kg m^2 about the COM, link axes."""
        return np.asarray(self.inertia, dtype=float)


@dataclass(frozen=True)
class KinematicChain:
    """A serial chain: base transform, n revolute DH rows, one fixed tip row, n links.

    Frames are numbered {0} (base) .. {n} (after each joint) and {n+1} (tip).

    Attributes:
        joints: the n revolute rows, in the order of q.
        tip: the fixed row from {n} to the end-effector frame {n+1}.
        links: n link inertias; ``links[i-1]`` is carried by frame {i}.
        base: (4, 4) fixed transform from {0} to the frame the first row starts from.
        frame_names: n + 1 names of frames {1}..{n+1}.
        base_name: name of frame {0} (the URDF root link).
        base_note: why the base transform is what it is.
    """

    joints: tuple[DHRow, ...]
    tip: DHRow
    links: tuple[LinkInertia, ...]
    base: tuple[tuple[float, ...], ...] = tuple(tuple(r) for r in np.eye(4))
    frame_names: tuple[str, ...] = ()
    base_name: str = "pelvis"
    base_note: str = ""
    aliases: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.joints)
        if n == 0:
            raise ModelError("a kinematic chain needs at least one joint, got 0")
        if len(self.links) != n:
            raise ModelError(
                f"chain has {n} joints but {len(self.links)} links; need one per joint"
            )
        if not self.frame_names:
            object.__setattr__(
                self, "frame_names", (*(j.name for j in self.joints), self.tip.name)
            )
        if len(self.frame_names) != n + 1:
            raise ModelError(
                f"frame_names must name frames 1..{n + 1} ({n + 1} names), "
                f"got {len(self.frame_names)}"
            )
        if len(set(j.name for j in self.joints)) != n:
            raise ModelError(f"joint names must be unique, got {[j.name for j in self.joints]}")
        B = np.asarray(self.base, dtype=float)
        if B.shape != (4, 4) or not np.allclose(B[3], [0, 0, 0, 1]):
            raise ModelError(f"base must be a homogeneous 4x4 transform, got {B!r}")

    @property
    def n(self) -> int:
        """Number of joints (degrees of freedom)."""
        return len(self.joints)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def q_min(self) -> np.ndarray:
        """(n,) rad, lower joint limits."""
        return np.array([j.q_min for j in self.joints])

    @property
    def q_max(self) -> np.ndarray:
        """(n,) rad, upper joint limits."""
        return np.array([j.q_max for j in self.joints])

    @property
    def base_matrix(self) -> np.ndarray:
        return np.asarray(self.base, dtype=float)

    def frame_index(self, frame: int | str) -> int:
        """Index 1..n+1 of a frame given by index, frame name, joint name or alias."""
        if isinstance(frame, (int, np.integer)) and not isinstance(frame, bool):
            if 1 <= int(frame) <= self.n + 1:
                return int(frame)
            raise ModelError(f"frame index must be in 1..{self.n + 1}, got {frame}")
        if isinstance(frame, str):
            if frame in self.frame_names:
                return self.frame_names.index(frame) + 1
            if frame in self.joint_names:
                return self.joint_names.index(frame) + 1
            if frame in self.aliases:
                return int(self.aliases[frame])
        allowed = sorted(set(self.frame_names) | set(self.joint_names) | set(self.aliases))
        raise ModelError(
            f"frame must be an index 1..{self.n + 1} or one of {allowed}, got {frame!r}"
        )

    def with_limits(self, limits: Mapping[str, tuple[float, float]]) -> KinematicChain:
        """Copy with the range of motion of the named joints replaced (rad)."""
        unknown = set(limits) - set(self.joint_names)
        if unknown:
            raise ModelError(
                f"range of motion given for unknown joint(s) {sorted(unknown)}; "
                f"joints are {list(self.joint_names)}"
            )
        rows = tuple(
            replace(j, q_min=float(limits[j.name][0]), q_max=float(limits[j.name][1]))
            if j.name in limits
            else j
            for j in self.joints
        )
        return replace(self, joints=rows)


def _principal_inertia(seg: Segment) -> tuple[tuple[float, float, float], ...]:
    """Diagonal (I_long, I_sag, I_trans) about the COM in link axes (x long, z flexion)."""
    Ixx, Iyy, Izz = seg.inertia
    return ((Ixx, 0.0, 0.0), (0.0, Iyy, 0.0), (0.0, 0.0, Izz))


def _thigh_inertia(seg: Segment) -> tuple[tuple[float, float, float], ...]:
    """Diagonal inertia about the COM in the thigh frame {3} of :func:`leg5_chain`:
    x3 posterior, y3 medial (along the flexion axis), z3 distal along the thigh, so
    (I_sag, I_trans, I_long) (``Segment.inertia`` is (I_long, I_sag, I_trans))."""
    I_long, I_sag, I_trans = seg.inertia
    return ((I_sag, 0.0, 0.0), (0.0, I_trans, 0.0), (0.0, 0.0, I_long))


DEG = math.pi / 180.0

#: The hip's angles, written into files that carry joint angles (session logs): the ISB /
#: OpenSim sequence of :func:`leg5_chain`. Files without it predate it (the paper's order).
HIP_CONVENTION = "isb"

#: Range of motion (deg) of the seed's Table 1, anatomical (ISB) angles, in q order.
LEG5_ROM_DEG: dict[str, tuple[float, float]] = {
    "hip_flexion": (-30.0, 100.0),
    "hip_abduction": (-20.0, 40.0),
    "hip_rotation": (-50.0, 40.0),
    "knee_flexion": (0.0, 150.0),
    "ankle_dorsiflexion": (-40.0, 20.0),
}

_BASE_NOTE = (
    "Translation (0, hip_half_width, 0) from the pelvis centre to the right hip "
    "centre along y0. Table 2 cannot hold it: a DH row translates only along x0 "
    "(up the trunk) and z1, neither of which is lateral here."
)
_ALIASES = {"hip": 1, "knee": 4, "ankle": 5, "end_effector": 6}


def _rom(limits_deg: Mapping[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    return {k: (lo * DEG, hi * DEG) for k, (lo, hi) in limits_deg.items()}


def _distal_rows(l2: float, l3: float, rom: Mapping[str, tuple[float, float]],
                 knee: DHRow) -> tuple[tuple[DHRow, DHRow], DHRow]:
    """The ankle row and the tip row (the same in both hip orders)."""
    ankle = DHRow(
        "ankle_dorsiflexion", alpha=0.0, a=l2, d=0.0, theta_offset=90 * DEG,
        q_min=rom["ankle_dorsiflexion"][0], q_max=rom["ankle_dorsiflexion"][1],
        note=(
            "theta5 = phi5 would lay the foot along the shank at phi5 = 0; the 90 deg "
            "offset makes phi5 = 0 the neutral ankle (foot perpendicular to the shank)."
        ),
    )
    tip = DHRow(
        "toe", alpha=0.0, a=l3, d=0.0, theta_offset=0.0,
        note="l3 = ankle to toe tip: de Leva's heel-to-toe foot length minus the heel offset.",
    )
    return (knee, ankle), tip


def _hip_base(hip_half_width: float) -> tuple[tuple[float, ...], ...]:
    base = np.eye(4)
    base[1, 3] = hip_half_width
    return tuple(tuple(r) for r in base)


def _leg(segments: Mapping[str, Segment], hip_half_width: float, hip: tuple[DHRow, ...],
         distal: tuple[DHRow, DHRow], tip: DHRow, thigh: LinkInertia,
         limits: Mapping[str, tuple[float, float]] | None) -> KinematicChain:
    """The chain of three hip rows (two massless links between them), knee, ankle, tip."""
    sh, ft = segments["shank"], segments["foot"]
    virtual = "virtual link between intersecting hip axes"
    links = (
        LinkInertia(f"{hip[0].name}_link", 0.0, source=virtual),
        LinkInertia(f"{hip[1].name}_link", 0.0, source=virtual),
        thigh,
        LinkInertia("shank", sh.mass, (sh.com, 0.0, 0.0), _principal_inertia(sh), sh.source),
        LinkInertia("foot", ft.mass, (ft.com, 0.0, 0.0), _principal_inertia(ft), ft.source),
    )
    chain = KinematicChain(
        joints=(*hip, *distal), tip=tip, links=links, base=_hip_base(hip_half_width),
        frame_names=(hip[0].name, hip[1].name, "thigh", "shank", "foot", "toe"),
        base_name="pelvis", base_note=_BASE_NOTE, aliases=_ALIASES,
    )
    return chain.with_limits(limits) if limits else chain


def leg5_chain(
    segments: Mapping[str, Segment],
    hip_half_width: float,
    limits: Mapping[str, tuple[float, float]] | None = None,
) -> KinematicChain:
    """The 5-DoF right leg, hip in the ISB / OpenSim order (the model's chain).

    Args:
        segments: "thigh", "shank", "foot" parameters (see ``anthropometry``).
        hip_half_width: m, lateral distance from the pelvis centre to the hip centre.
        limits: optional per-joint (q_min, q_max) in rad replacing ``LEG5_ROM_DEG``.

    q = (hip_flexion, hip_abduction, hip_rotation, knee_flexion, ankle_dorsiflexion).
    Frame {0} (pelvis centre): x0 up the trunk, y0 to the right (lateral for this
    right leg), z0 anterior. At q = 0 the leg hangs straight along -x0 with the foot
    pointing along +z0 (neutral standing).

    The hip turns first about the pelvis's lateral axis (flexion), then about the
    thigh's anterior axis as flexion left it (abduction), then about the thigh's own
    long axis (internal rotation): the femur relative to the pelvis is
    ``Ry(flexion) Rz(-abduction) Rx(rotation)`` in {0}'s axes, which is OpenSim's
    hip_r (gait2392, Rajagopal2015: ``Rz(hip_flexion) Rx(hip_adduction)
    Ry(hip_rotation)`` in its pelvis axes) with hip_adduction = -abduction. So each
    coordinate is the same anatomical motion in every posture, and the range of
    motion bounds the anatomical angles. The seed paper's Table 2 turns the other
    way round (rotation, abduction, flexion); :func:`paper_leg5_chain` keeps it.

    Link frames: {1} and {2} are massless (intersecting hip axes); the thigh's frame
    {3} sits at the knee centre with z3 distal along the thigh, x3 posterior and y3
    medial (standing); the shank's {4} at the knee and the foot's {5} at the ankle
    have x along the segment (distal, and toward the toe) and z lateral (the flexion
    axis), as in Table 2.
    """
    l1 = segments["thigh"].length
    l2 = segments["shank"].length
    l3 = segments["foot"].length
    rom = _rom(LEG5_ROM_DEG)
    hip = (
        DHRow(
            "hip_flexion", alpha=-90 * DEG, a=0.0, d=0.0, theta_offset=0.0,
            q_min=rom["hip_flexion"][0], q_max=rom["hip_flexion"][1],
            note=(
                "ISB order: flexion first, about z1 = y0 (lateral): alpha_0 = -90 deg turns "
                "z0 (anterior) onto y0, and +flexion swings the thigh forward."
            ),
        ),
        DHRow(
            "hip_abduction", alpha=90 * DEG, a=0.0, d=0.0, theta_offset=90 * DEG, sign=-1,
            q_min=rom["hip_abduction"][0], q_max=rom["hip_abduction"][1],
            note=(
                "About z2, the anterior axis carried by flexion (OpenSim's adduction "
                "axis): sign = -1 makes +phi2 abduction (the knee moves laterally)."
            ),
        ),
        DHRow(
            "hip_rotation", alpha=-90 * DEG, a=0.0, d=l1, theta_offset=90 * DEG, sign=-1,
            q_min=rom["hip_rotation"][0], q_max=rom["hip_rotation"][1],
            note=(
                "About z3, the thigh's own long axis (distal): sign = -1 makes +phi3 "
                "internal rotation. d3 = l1 puts frame {3} at the knee centre."
            ),
        ),
    )
    knee = DHRow(
        "knee_flexion", alpha=90 * DEG, a=0.0, d=0.0, theta_offset=90 * DEG, sign=-1,
        q_min=rom["knee_flexion"][0], q_max=rom["knee_flexion"][1],
        note=(
            "alpha_3 = 90 deg turns the thigh's long axis onto the lateral knee axis; the "
            "90 deg offset lays x4 along the shank; theta4 = -phi4 makes +phi4 flexion."
        ),
    )
    distal, tip = _distal_rows(l2, l3, rom, knee)
    th = segments["thigh"]
    thigh = LinkInertia("thigh", th.mass, (0.0, 0.0, th.com - l1), _thigh_inertia(th),
                        th.source)
    return _leg(segments, hip_half_width, hip, distal, tip, thigh, limits)


def paper_leg5_chain(
    segments: Mapping[str, Segment],
    hip_half_width: float,
    limits: Mapping[str, tuple[float, float]] | None = None,
) -> KinematicChain:
    """The seed paper's Table 2 hip order (rotation, abduction, flexion), corrected.

    For comparison with the paper only (``LowerLimb(chain=...)``, ``emsmpc model
    --hip-order paper``): q = (hip_rotation, hip_abduction, hip_flexion, knee_flexion,
    ankle_dorsiflexion), and the hip's first two axes are fixed in the pelvis, so they
    mean internal rotation and abduction only near 90 deg of hip flexion (seated). At
    q = 0 (standing, supine) "hip_rotation" moves the knee sideways, which is an
    abduction, and "hip_abduction" spins the thigh about its own axis. With hip flexion
    at exactly 90 deg and one of the other two at 0 the two orders give the same pose.
    The muscles, the problems and every file use :func:`leg5_chain`.
    """
    l1 = segments["thigh"].length
    l2 = segments["shank"].length
    l3 = segments["foot"].length
    rom = _rom(LEG5_ROM_DEG)
    hip = (
        DHRow(
            "hip_rotation", alpha=0.0, a=0.0, d=0.0, theta_offset=90 * DEG, sign=-1,
            q_min=rom["hip_rotation"][0], q_max=rom["hip_rotation"][1],
            note=(
                "alpha_0 = 0 makes x0 point up the trunk (the thigh lies along -x0 at q = 0 "
                "whatever alpha_0 is) and z0 anterior, so +hip flexion swings the thigh "
                "forward. sign = -1: with theta1 = +phi1 + 90 a positive angle turns the "
                "right thigh externally (the hanging shank swings medially when seated); "
                "the printed 'int+' convention needs theta1 = -phi1 + 90."
            ),
        ),
        DHRow(
            "hip_abduction", alpha=-90 * DEG, a=0.0, d=0.0, theta_offset=90 * DEG,
            q_min=rom["hip_abduction"][0], q_max=rom["hip_abduction"][1],
        ),
        DHRow(
            "hip_flexion", alpha=90 * DEG, a=0.0, d=0.0, theta_offset=90 * DEG,
            q_min=rom["hip_flexion"][0], q_max=rom["hip_flexion"][1],
        ),
    )
    knee = DHRow(
        "knee_flexion", alpha=0.0, a=l1, d=0.0, theta_offset=0.0, sign=-1,
        q_min=rom["knee_flexion"][0], q_max=rom["knee_flexion"][1],
        note=(
            "z3, z4, z5 are parallel, so theta4 = +phi4 would make a positive knee angle "
            "extension; theta4 = -phi4 makes +phi4 flexion."
        ),
    )
    distal, tip = _distal_rows(l2, l3, rom, knee)
    th = segments["thigh"]
    thigh = LinkInertia("thigh", th.mass, (th.com, 0.0, 0.0), _principal_inertia(th),
                        th.source)
    return _leg(segments, hip_half_width, hip, distal, tip, thigh, limits)
