"""The reference problems K1 and L5 (docs/problems.md), written once, as factories.

    from emsmpc.ocp import problems
    k1 = problems.k1()              # seated knee extension, knee only (nx 4, nu 2)
    l5 = problems.l5(N=50)          # full leg (nx 20, nu 10), a longer horizon
    l3 = problems.chain(("hip_flexion", "knee_flexion", "ankle_dorsiflexion"))  # in between

Each returns an inert :class:`Problem`: the model (whose ``ode`` is the leg ODE with
the nominal parameters as default ``p``), the start state, the exercise reference,
bounds and the controller settings. Every number of the reference problems (docs/
docs/problems.md) lives in the defaults below or in the factory's keywords, and any
of them can be overridden by keyword; the closed-loop test around a problem (plant
mismatch, sensor noise, duration) is :mod:`emsmpc.sim.scenario`'s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from emsmpc.checks import integer, non_negative, number, positive
from emsmpc.errors import ConfigError
from emsmpc.models.leg import LegModel, Recruitment
from emsmpc.models.muscle import MUSCLE_GROUPS, DeviceProfile
from emsmpc.models.posture import Posture
from emsmpc.models.subject import JOINT_NAMES, Subject
from emsmpc.ocp.references import Reference, via_pose_reference_deg

#: Longest delay a controller compensates, s: electromechanical delays of stimulated
#: muscle are 20-100 ms and grow with fatigue (Sharma et al. 2011, Merad et al. 2016);
#: beyond a quarter second the in-flight commands outweigh the horizon's first half.
MAX_DELAY_S = 0.25


def check_delay(value: object, field: str = "delay_s") -> float:
    """A delay in s within [0, :data:`MAX_DELAY_S`], or ConfigError naming ``field``."""
    return number(value, field, "s", low=0.0, high=MAX_DELAY_S, low_open=False)


@dataclass(frozen=True)
class ControllerSettings:
    """Sampling, horizon and the stage cost of docs/problems.md.

    Stage cost (q in rad): (q - q_ref)' Wq (q - q_ref) + (qd - qd_ref)' Wv (qd - qd_ref)
    + u' R u + du' S du; terminal cost = terminal_factor x the stage state cost.
    Weights are scalars (times the identity).
    """

    dt: float = 0.02  # s, 50 Hz: one stimulation period at 50 Hz
    N: int = 25  # stages, 0.5 s
    Wq: float = 100.0
    Wv: float = 1.0
    R: float = 1.0
    S: float = 10.0
    terminal_factor: float = 10.0
    #: s, the delay between a command leaving the controller and the torque it causes
    #: (electromechanical delay plus the loop's own latency) that the controller
    #: compensates; 0 = none. Need not be a whole number of samples.
    delay_s: float = 0.0
    #: Linear effort weight per unit of control (controls are >= 0: an L1 cost, which
    #: plans exact zeros for groups not needed, instead of small ones).
    L1: float = 0.0
    #: Co-activation weight: C r_a r_b for each antagonist pair, added to R's
    #: off-diagonal; 0 <= C <= 2 R keeps the effort term convex.
    C: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "dt", positive(self.dt, "dt", "s"))
        integer(self.N, "N", low=1)
        for name in ("Wq", "Wv", "R", "S", "terminal_factor", "L1", "C"):
            object.__setattr__(self, name, non_negative(getattr(self, name), name))
        if self.C > 2 * self.R:
            raise ConfigError(f"C must be at most 2 R = {2 * self.R:g} (a convex effort "
                              f"term), got {self.C:g}")
        object.__setattr__(self, "delay_s", check_delay(self.delay_s))


@dataclass(frozen=True)
class Problem:
    """A reference problem: model, start, exercise, bounds, settings; the optimal-control
    problem only (the closed-loop test around it is :mod:`emsmpc.sim.scenario`'s).

    Attributes:
        name: "K1", "L5", or "L1" ... "L5" for :func:`chain`.
        model: the leg model (controls are ``model.stimulated``).
        x0: (nx,) the start state (start pose, at rest, no activation, full fitness).
        reference: q_ref(t) for the model's free joints.
        settings: sampling, horizon, cost weights.
        q_min, q_max: (nq,) rad, range of motion of the free joints.
        u_min, u_max: (nu,) stimulation bounds (0 and 1).
        description: one line.
    """

    name: str
    model: LegModel
    x0: np.ndarray
    reference: Reference
    settings: ControllerSettings = field(default_factory=ControllerSettings)
    q_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q_max: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u_max: np.ndarray = field(default_factory=lambda: np.zeros(0))
    description: str = ""

    @property
    def dt(self) -> float:
        return self.settings.dt

    @property
    def x_min(self) -> np.ndarray:
        """(nx,) state lower bounds: the model's, with this problem's RoM on q."""
        out = np.array(self.model.x_min, dtype=float)
        out[: self.model.nq] = self.q_min
        return out

    @property
    def x_max(self) -> np.ndarray:
        """(nx,) state upper bounds: the model's, with this problem's RoM on q."""
        out = np.array(self.model.x_max, dtype=float)
        out[: self.model.nq] = self.q_max
        return out

    @property
    def N(self) -> int:
        return self.settings.N

    @property
    def delay_s(self) -> float:
        """s, the command-to-torque delay the controllers compensate (settings.delay_s)."""
        return self.settings.delay_s


def _controller_settings(kw: Mapping[str, Any], own: tuple[str, ...] = ()) -> ControllerSettings:
    ctrl_names = {f.name for f in fields(ControllerSettings)}
    unknown = set(kw) - ctrl_names
    if unknown:
        raise ConfigError(
            f"unknown problem setting(s) {sorted(unknown)}; allowed: "
            f"{sorted(ctrl_names | set(own))} (the closed-loop test's plant, noise and "
            "duration are emsmpc.sim.scenario.ClosedLoopSettings)"
        )
    return replace(ControllerSettings(), **kw)


def _assemble(
    name: str, model: LegModel, reference: Reference, description: str,
    settings: Mapping[str, Any], own: tuple[str, ...] = (),
) -> Problem:
    ctrl = _controller_settings(settings, own)
    if tuple(reference.joint_names) != model.free_joints:
        raise ConfigError(
            f"{name}'s reference must give the joints {list(model.free_joints)} in this order, "
            f"got {list(reference.joint_names)}"
        )
    reference.check_within(model.q_min, model.q_max)
    return Problem(
        name=name,
        model=model,
        x0=model.state(),
        reference=reference,
        settings=ctrl,
        q_min=model.q_min.copy(),
        q_max=model.q_max.copy(),
        u_min=np.zeros(model.nu),
        u_max=np.ones(model.nu),
        description=description,
    )


def samples_for(
    duration: object, dt: float, field: str = "duration", upper: float | None = None,
    why: str = "",
) -> int:
    """How many samples of dt (s) a duration (s) spans: the one rule of every command
    and run. ``duration`` must be a finite number of seconds, at least one sample and at
    most ``upper``; it is rounded to the nearest whole number of samples (the caller
    reports the duration used, samples x dt). ConfigError names ``field`` otherwise, and
    ``why`` the upper bound is there."""
    d = number(duration, field, "s", low=0.0)
    if d < dt * (1 - 1e-9):
        raise ConfigError(f"{field} must be at least one sample ({dt:g} s), got {duration!r}")
    if upper is not None and d > upper:
        raise ConfigError(f"{field} must be at most {upper:g} s{why}, got {duration!r}")
    return max(1, round(d / dt))


#: The seated pose (hip flexion, abduction, rotation, knee, ankle), deg.
SEATED_POSE_DEG: tuple[float, ...] = Posture.SEATED.default_q_deg
#: One stimulation period per sample: the device runs at the controller's 50 Hz.
STIMULATION_FREQUENCY_HZ = 50.0


def k1(
    subject: Subject | None = None,
    *,
    knee_start_deg: float = 90.0,
    knee_target_deg: float = 30.0,
    move_s: float = 2.0,
    hold_s: float = 1.0,
    fatigue: bool = False,
    recruitment: str | Recruitment = Recruitment.SMOOTH,
    device: DeviceProfile | None = None,
    reference: Reference | None = None,
    **settings: Any,
) -> Problem:
    """K1: seated knee extension, knee only; quadriceps and hamstrings stimulated.

    Hip and ankle locked at the seated pose; the knee goes from ``knee_start_deg`` to
    ``knee_target_deg`` along a minimum-jerk move of ``move_s``, holds ``hold_s`` and
    returns in ``move_s``, repeated (period 5 s by default). Why 30 deg and not 10:
    docs/problems.md (the stretched hamstrings' passive moment).
    ``reference``: another exercise for the knee (e.g. loaded from a file) instead.
    ``settings``: any field of :class:`ControllerSettings`.
    """
    pose = [math.radians(v) for v in SEATED_POSE_DEG]
    pose[JOINT_NAMES.index("knee_flexion")] = math.radians(knee_start_deg)
    locked = {j: pose[i] for i, j in enumerate(JOINT_NAMES) if j != "knee_flexion"}
    model = LegModel(
        subject,
        "seated",
        stimulated=_electrodes(subject, ("knee_extensors", "knee_flexors")),
        locked=locked,
        fatigue=fatigue,
        recruitment=recruitment,
        device=device or DeviceProfile(frequency_hz=STIMULATION_FREQUENCY_HZ),
        start_pose=pose,
    )
    reference = reference or via_pose_reference_deg(
        ("knee_flexion",),
        (knee_start_deg,),
        [((knee_target_deg,), move_s, hold_s), ((knee_start_deg,), move_s, 0.0)],
    )
    desc = (
        f"K1: seated knee extension {knee_start_deg:g} -> {knee_target_deg:g} deg "
        f"({move_s:g} s, hold {hold_s:g} s, back {move_s:g} s), knee extensors and flexors"
    )
    return _assemble("K1", model, reference, desc, settings, _K1_KEYWORDS)


#: L5 via-poses (hip flexion, abduction, rotation, knee, ankle) deg, (target, move s,
#: hold s).
L5_MOVES_DEG: tuple[tuple[tuple[float, ...], float, float], ...] = (
    ((90.0, 0.0, -15.0, 90.0, 0.0), 2.0, 0.5),  # external rotation swings the shank
    ((90.0, 0.0, 0.0, 90.0, 0.0), 2.0, 0.0),
    ((90.0, 20.0, 0.0, 30.0, -20.0), 3.0, 1.0),  # abduction, knee extension, plantarflexion
    ((90.0, 0.0, 0.0, 90.0, 0.0), 3.0, 0.0),
)


def l5(
    subject: Subject | None = None,
    *,
    moves_deg: tuple[tuple[tuple[float, ...], float, float], ...] = L5_MOVES_DEG,
    fatigue: bool = False,
    recruitment: str | Recruitment = Recruitment.SMOOTH,
    device: DeviceProfile | None = None,
    reference: Reference | None = None,
    **settings: Any,
) -> Problem:
    """L5: all five joints free, all ten groups stimulated, seated with the thigh on the
    seat; the via-poses of docs/problems.md (period 11.5 s), repeated.
    ``reference``: another exercise for the five joints (e.g. loaded from a file) instead.
    ``settings``: any field of :class:`ControllerSettings`.
    """
    problem = chain(JOINT_NAMES, subject, moves_deg=moves_deg, fatigue=fatigue,
                    recruitment=recruitment, device=device, reference=reference, **settings)
    desc = "L5: full leg, rotation then abduction with knee extension and plantarflexion"
    return replace(problem, description=desc)


#: The joint sets of the model-size series, 1 to 5 free joints (chain order): the knee;
#: knee and ankle; hip flexion, knee and ankle (the sagittal leg); plus hip abduction;
#: all five (the model of L5). ``chain(SCALING_CHAIN[n - 1])`` is problem "L<n>".
SCALING_CHAIN: tuple[tuple[str, ...], ...] = (
    ("knee_flexion",),
    ("knee_flexion", "ankle_dorsiflexion"),
    ("hip_flexion", "knee_flexion", "ankle_dorsiflexion"),
    ("hip_flexion", "hip_abduction", "knee_flexion", "ankle_dorsiflexion"),
    JOINT_NAMES,
)


def _checked_free_joints(free_joints: object) -> tuple[str, ...]:
    """``free_joints`` as a tuple in chain order, or ConfigError naming the field."""
    allowed = list(JOINT_NAMES)
    if isinstance(free_joints, str) or not isinstance(free_joints, (tuple, list)):
        raise ConfigError(
            f"free_joints must be a tuple of joint names from {allowed}, got {free_joints!r}"
        )
    names = list(free_joints)
    if not names:
        raise ConfigError(f"free_joints must name at least one joint of {allowed}, got []")
    for j in names:
        if j not in JOINT_NAMES:
            raise ConfigError(f"free_joints: {j!r} is not a joint; allowed: {allowed}")
    if len(set(names)) != len(names):
        raise ConfigError(f"free_joints lists a joint twice: {names}; allowed: {allowed}")
    return tuple(j for j in JOINT_NAMES if j in names)


def chain(
    free_joints: tuple[str, ...] | list[str],
    subject: Subject | None = None,
    *,
    moves_deg: tuple[tuple[tuple[float, ...], float, float], ...] = L5_MOVES_DEG,
    posture: str | Posture = Posture.SEATED,
    fatigue: bool = False,
    recruitment: str | Recruitment = Recruitment.SMOOTH,
    device: DeviceProfile | None = None,
    reference: Reference | None = None,
    **settings: Any,
) -> Problem:
    """Problem "L<n>": the L5 exercise on a leg with only ``free_joints`` free (n of them).

    The models between K1 (knee only) and L5 (all five joints), for measuring how cost
    grows with model size (``benchmarks/scaling.py``; :data:`SCALING_CHAIN` lists the
    sets used there).

    - Free: ``free_joints`` (any order; the model keeps chain order, which is also the
      order of q, of the reference and of ``Problem.q_min``).
    - Posture: seated (default), standing or supine (:class:`~emsmpc.models.Posture`:
      gravity in the pelvis frame, the start pose, the seat only when seated). The
      joint angles are anatomical in every posture, so the range of motion bounds the
      same motions lying or standing as seated.
    - Locked: every other joint, at the posture's start pose (seated:
      :data:`SEATED_POSE_DEG`, hip flexion 90, abduction 0, rotation 0, knee 90, ankle 0
      deg, as K1 locks hip and ankle; standing and supine: the leg straight, q = 0).
      Seated, the seat stays (placed for the seated pose, as in K1 and L5); with hip
      flexion locked it only acts through the free hip joints, if any. Supine, a locked
      hip flexion stands for the table that carries the leg.
    - Stimulated: both groups of every free joint (2 n controls, the subject's
      electrodes permitting), none on a locked joint: nu = 2 n and nx = 4 n (q, qd and
      one activation per group; 6 n with fatigue).
    - Reference: the L5 via-poses ``moves_deg`` (5-joint poses, deg; default
      :data:`L5_MOVES_DEG`, period 11.5 s, seated only: another posture needs its own)
      restricted to the free joints, from the start pose: the same timeline as L5, so a
      joint that does not move in a segment holds (the knee alone holds 90 deg for the
      first 4.5 s, then extends to 30 deg).
    - Name: ``f"L{n}"``; ``chain(JOINT_NAMES)`` is the same problem as :func:`l5` (same
      ODE, reference, bounds and settings), under the name "L5".

    ``reference``: another exercise for the free joints instead. ``settings``: any field
    of :class:`ControllerSettings` (e.g. ``N=50``).
    Raises ConfigError for an unknown, repeated or empty ``free_joints``.
    """
    free = _checked_free_joints(free_joints)
    posture = Posture.parse(posture)
    if posture is not Posture.SEATED and moves_deg is L5_MOVES_DEG and reference is None:
        raise ConfigError(
            f"moves_deg must be given for a {posture.value} problem: the L5 moves are seated "
            "(hip flexion 90 deg), e.g. moves_deg=(((0, 30, 0, 0, 0), 2.0, 1.0), "
            "((0, 0, 0, 0, 0), 2.0, 0.0)) for a supine hip abduction")
    for target, _, _ in moves_deg:
        if len(target) != len(JOINT_NAMES):
            raise ConfigError(
                f"moves_deg poses must give the {len(JOINT_NAMES)} joints {list(JOINT_NAMES)}, "
                f"got {target!r}"
            )
    idx = [JOINT_NAMES.index(j) for j in free]
    start_deg = posture.default_q_deg
    pose = [math.radians(v) for v in start_deg]
    locked = {j: pose[i] for i, j in enumerate(JOINT_NAMES) if j not in free}
    groups = tuple(g.name for g in MUSCLE_GROUPS if JOINT_NAMES[g.joint] in free)
    model = LegModel(
        subject,
        posture,
        stimulated=_electrodes(subject, groups),
        locked=locked,
        fatigue=fatigue,
        recruitment=recruitment,
        device=device or DeviceProfile(frequency_hz=STIMULATION_FREQUENCY_HZ),
        start_pose=pose,
    )
    reference = reference or via_pose_reference_deg(
        free,
        tuple(start_deg[i] for i in idx),
        tuple((tuple(target[i] for i in idx), d, h) for target, d, h in moves_deg),
    )
    name = f"L{len(free)}"
    held = ", ".join(f"{j} {start_deg[JOINT_NAMES.index(j)]:g}" for j in locked) or "none"
    what = "the L5 exercise" if moves_deg is L5_MOVES_DEG else "an exercise"
    desc = (
        f"{name}: {what}, {posture.value}, with {', '.join(free)} free; locked (deg): "
        f"{held}; {len(model.stimulated)} groups stimulated"
    )
    return _assemble(name, model, reference, desc, settings, _CHAIN_KEYWORDS)


def _electrodes(subject: Subject | None, wanted: tuple[str, ...]) -> tuple[str, ...]:
    """The problem's groups, limited to those the subject carries electrodes on."""
    have = subject.electrodes if subject is not None else None
    if not have:
        return wanted
    groups = tuple(g for g in wanted if g in have)
    if not groups:
        raise ConfigError(
            f"the subject has electrodes on {list(have)} but this problem stimulates "
            f"{list(wanted)}: no group left to control"
        )
    return groups


_COMMON_KEYWORDS = ("subject", "fatigue", "recruitment", "device", "reference")
_K1_KEYWORDS = (*_COMMON_KEYWORDS, "knee_start_deg", "knee_target_deg", "move_s", "hold_s")
_L5_KEYWORDS = (*_COMMON_KEYWORDS, "moves_deg")
_CHAIN_KEYWORDS = (*_L5_KEYWORDS, "free_joints", "posture")
PROBLEMS = {"K1": k1, "L5": l5}
