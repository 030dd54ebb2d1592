"""The runner's limiter: every command it sends goes through the session's one
:class:`~emsmpc.controllers.safety.SafetyLayer`, whatever the controller did.

:func:`limit_command` applies, in the order a controller of emsmpc uses: the
range-of-motion guard on the measured q (:meth:`SafetyLayer.rom_guard`), the limiter
against what was last *sent* (:meth:`SafetyLayer.limit`: non-finite -> 0, bounds and
device-unit caps, the current ceiling, the rate limit), then
:meth:`SafetyLayer.command`, which recomputes the device units (current mA, pulse
width us, charge per phase uC) from the limited u. A command that already went through
the same layer with the same q and previous output comes out unchanged (each step is
idempotent), so a limiting controller is not limited twice.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from emsmpc.controllers.base import Command
from emsmpc.controllers.safety import SafetyLayer

__all__ = ["limit_command"]


def _request(u: Any, nu: int) -> np.ndarray | None:
    try:
        arr = np.array(u, dtype=float)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == (nu,) else None


def limit_command(safety: SafetyLayer, command: Command, q: Any | None,
                  u_sent: np.ndarray) -> tuple[Command, np.ndarray]:
    """(the command to send, runner_limited): ``command`` through the safety layer.

    Args:
        safety: the session's safety layer.
        command: what the controller returned (``u``: (nu,) requested intensities).
        q: (nq,) rad, the measured joint angles for the RoM guard; None: no reading
            (the guard is skipped; the rate limit and bounds still apply).
        u_sent: (nu,) the intensities last sent (the rate limit's reference).

    Returns:
        The Command with the limited ``u``, its device units recomputed, ``limited``
        the controller's flags or the runner's; and runner_limited: (nu,) bool, the
        channels whose u the runner changed (all True for an unreadable u).
    """
    nu = safety.nu
    req = _request(command.u, nu)
    u = np.zeros(nu) if req is None else req
    if q is not None:
        u, _ = safety.rom_guard(q, u)
    u, _ = safety.limit(u, u_sent)
    out = safety.command(u, command.status, command.fallback_reason)
    changed = np.ones(nu, dtype=bool) if req is None else ~(out.u == req)
    given = _request(command.limited, nu)
    limited = changed if given is None else (given != 0) | changed
    sent = dataclasses.replace(command, u=out.u, limited=limited, current_ma=out.current_ma,
                               pulse_width_us=out.pulse_width_us, charge_uc=out.charge_uc)
    return sent, changed
