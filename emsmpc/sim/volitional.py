"""A subject who takes part: volitional activation in the plant, and the EMG it makes.

:class:`VolitionalActivity` is one muscle group's own activation during a run: ``level``
(in [0, 1]) while the reference moves the group's joint the way the group pulls it
(``during="concentric"``: a subject who helps the movement) or throughout
(``"always"``), switched on and off through a first-order lag of ``tau_s``. The plant
adds it to the stimulated activation (the model's ``a_vol`` parameters).

:class:`EmgInTheLoop` turns each sample's activations into surface EMG (the volitional
part, the pulse artefacts and M-waves of the stimulated channels:
:class:`~emsmpc.sim.emg_sensors.SyntheticEmg`) and runs it through the online EMG path
(:class:`~emsmpc.sensing.emg.EmgActivation`: blanking, M-wave removal, envelope,
CEINMS activation dynamics), so the controller receives what an EMG amplifier would
give it: the volitional activation per stimulated group, late by the envelope filter
and the activation dynamics, and noisy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from emsmpc.checks import number, positive
from emsmpc.errors import ConfigError
from emsmpc.models.leg import LegModel
from emsmpc.models.muscle import MUSCLE_GROUP_NAMES
from emsmpc.models.subject import EmgChannel
from emsmpc.ocp.problems import Problem
from emsmpc.sensing.emg import EmgActivation, EmgSettings
from emsmpc.sensing.emg_activation import ActivationParameters
from emsmpc.sim.emg_sensors import SyntheticEmg, SyntheticEmgSettings

#: When a volitional activity is on.
VOLITIONAL_PHASES = ("concentric", "always")


@dataclass(frozen=True)
class VolitionalActivity:
    """One group's own activation (module docstring).

    Attributes:
        group: a muscle group; it must be stimulated in the problem (its torque is the
            model's).
        level: activation in [0, 1] while on.
        during: "concentric" (while the reference moves the group's joint its way,
            faster than ``min_speed_rad_s``) or "always".
        tau_s: s, > 0, the on/off lag.
        min_speed_rad_s: rad/s, >= 0, the reference speed below which "concentric" is off.
    """

    group: str
    level: float
    during: str = "concentric"
    tau_s: float = 0.1
    min_speed_rad_s: float = 0.05

    def __post_init__(self) -> None:
        if self.group not in MUSCLE_GROUP_NAMES:
            raise ConfigError(f"volitional group {self.group!r} is not a muscle group; "
                              f"allowed: {', '.join(MUSCLE_GROUP_NAMES)}")
        number(self.level, "volitional level", low=0.0, high=1.0, low_open=False,
               high_open=False)
        if self.during not in VOLITIONAL_PHASES:
            raise ConfigError(f"volitional during must be one of {list(VOLITIONAL_PHASES)}, "
                              f"got {self.during!r}")
        positive(self.tau_s, "volitional tau_s", "s")
        number(self.min_speed_rad_s, "volitional min_speed_rad_s", "rad/s", low=0.0,
               low_open=False)


def volitional_profile(problem: Problem, activities: Sequence[VolitionalActivity],
                       t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(excitation, activation), each (K, n_stim), of every stimulated group at the
    sample times t (K,) s: the neural drive (``level`` while on; what EMG measures) and
    the activation it makes through the first-order lag ``tau_s`` (what the muscle
    adds to the stimulated activation); zeros for groups without an activity (summed
    and capped at 1 when several name one group)."""
    m = problem.model
    t = np.asarray(t, dtype=float).reshape(-1)
    out = np.zeros((t.size, m.n_stim))
    drive = np.zeros((t.size, m.n_stim))
    if not activities:
        return drive, out
    _, qd_ref, _ = problem.reference(t)
    dt = float(problem.dt)
    for act in activities:
        if act.group not in m.stimulated:
            raise ConfigError(f"volitional group {act.group!r} is not stimulated in "
                              f"{problem.name} (stimulated: {list(m.stimulated)}): its "
                              "torque is not in the model")
        k = m.stimulated.index(act.group)
        prm = m.muscles[act.group]
        if act.during == "always":
            gate = np.ones(t.size)
        else:
            j = m.free_joints.index(_joint_name(m, prm.joint))
            gate = (prm.sign * qd_ref[:, j] > act.min_speed_rad_s).astype(float)
        lag = math.exp(-dt / act.tau_s)
        a = np.zeros(t.size)
        for i in range(1, t.size):  # exact first-order lag over each sample
            a[i] = lag * a[i - 1] + (1.0 - lag) * gate[i]
        out[:, k] += act.level * a
        drive[:, k] += act.level * gate
    return np.clip(drive, 0.0, 1.0), np.clip(out, 0.0, 1.0)


def _joint_name(m: LegModel, joint: int) -> str:
    from emsmpc.models.subject import JOINT_NAMES

    name = JOINT_NAMES[joint]
    if name not in m.free_joints:
        raise ConfigError(f"joint {name} is locked: no volitional motion there")
    return name


class EmgInTheLoop:
    """Synthetic EMG of one sample at a time through the online EMG path (module
    docstring).

    Args:
        model: the plant's model (its stimulated groups are the channels unless the
            subject has an ``[emg]`` table for them).
        device_frequency_hz: Hz, the stimulation frequency (one pulse per period while
            a channel's intensity is above 0).
        fs_hz: Hz, the EMG's sampling rate.
        seed: of the EMG noise (a new block of noise every sample).
        synthetic: the synthetic EMG's scales.
    """

    def __init__(self, model: LegModel, device_frequency_hz: float, fs_hz: float = 2000.0,
                 seed: int = 0, synthetic: SyntheticEmgSettings | None = None) -> None:
        self.model = model
        self.groups = tuple(model.stimulated)
        self.synthetic = synthetic or SyntheticEmgSettings()
        table = {c.group: c for c in getattr(model.subject, "emg", ())}
        self.channels = tuple(
            replace(table[g], mvc=self.synthetic.mvc) if g in table
            else EmgChannel(name=g, group=g, mvc=self.synthetic.mvc) for g in self.groups)
        self.fs_hz = float(fs_hz)
        self.frequency_hz = float(device_frequency_hz)
        self.seed = int(seed)
        # A near-linear activation shape: the synthetic EMG's envelope is proportional
        # to the activation it was made from, so A -> 0 reads it back unbiased.
        act = ActivationParameters.critically_damped(0.04, 100.0, -0.01, 0.015)
        self.path = EmgActivation(self.channels, self.fs_hz,
                                  EmgSettings(activation=act))
        self._k = 0
        self._t_next = 0.0

    def sample(self, t0: float, dt: float, t_fine: np.ndarray, a_fine: np.ndarray,
               u_fine: np.ndarray, e_vol: np.ndarray) -> np.ndarray:
        """The volitional activation per stimulated group (n_stim,) the EMG path gives
        after the sample [t0, t0 + dt): t_fine (M,) s the plant's grid over it, a_fine
        (M, n_stim) the stimulated activations (their M-waves), u_fine (M, n_stim) the
        applied intensities (their pulses), e_vol (n_stim,) the volitional excitation
        held over the sample (the EMG's amplitude: EMG precedes the activation it
        causes). NaN where the path has no estimate yet."""
        n = max(1, round(dt * self.fs_hz))
        t = self._t_next + np.arange(n) / self.fs_hz
        self._t_next = t[-1] + 1.0 / self.fs_hz
        evoked = np.clip(np.column_stack([np.interp(t, t_fine, a_fine[:, k])
                                          for k in range(a_fine.shape[1])]), 0.0, 1.0)
        vol = np.tile(np.clip(e_vol, 0.0, 1.0), (n, 1))
        # The stimulator's pulse train on its own clock, k / f; a channel pulses while
        # its applied intensity is above 0.
        f = self.frequency_hz
        train = np.arange(math.ceil(t[0] * f - 1e-9), math.ceil(self._t_next * f - 1e-9)) / f
        pulses = {}
        for k, g in enumerate(self.groups):
            on = np.interp(train, t_fine, u_fine[:, k], left=u_fine[0, k]) > 0.0
            pulses[g] = train[on]
        gen = SyntheticEmg(self.groups, self.fs_hz, seed=self.seed * 1_000_003 + self._k,
                           settings=self.synthetic)
        self._k += 1
        x = gen.generate(t, vol, evoked, pulses)
        est = self.path.update(t, x, pulses)
        if not est.valid:
            return np.full(len(self.groups), np.nan)
        return np.array([est.group(g) for g in self.groups])


__all__ = ["VOLITIONAL_PHASES", "EmgInTheLoop", "VolitionalActivity", "volitional_profile"]
