"""Postures: the direction of gravity in the pelvis frame {0} and a default pose.

Frame {0}: x0 up the trunk, y0 to the right, z0 anterior (see ``chain.leg5_chain``).
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np

from emsmpc.errors import ModelError, parse_choice

#: Standard gravity, m/s^2.
G0 = 9.81


class Posture(str, Enum):
    """Body posture; sets gravity in {0} and the default joint pose."""

    SEATED = "seated"  # trunk upright, hip and knee flexed 90 deg, thigh on a seat
    STANDING = "standing"  # trunk upright, leg straight
    SUPINE = "supine"  # lying on the back: gravity along the posterior axis

    @classmethod
    def parse(cls, value: str | Posture) -> Posture:
        return parse_choice(cls, value, "posture", ModelError)

    @property
    def gravity(self) -> np.ndarray:
        """(3,) m/s^2, gravity vector in {0}."""
        if self is Posture.SUPINE:
            return np.array([0.0, 0.0, -G0])  # z0 anterior points up when lying supine
        return np.array([-G0, 0.0, 0.0])  # x0 up the trunk

    @property
    def default_q_deg(self) -> tuple[float, ...]:
        """Default pose (hip flexion, abduction, rotation, knee, ankle), deg."""
        if self is Posture.SEATED:
            return (90.0, 0.0, 0.0, 90.0, 0.0)
        return (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def default_q(self) -> np.ndarray:
        """(5,) rad, default pose."""
        return np.array([math.radians(v) for v in self.default_q_deg])
