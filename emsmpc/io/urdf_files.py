"""The leg model as a URDF file (Pinocchio, ROS and most robotics tools load it)."""

from __future__ import annotations

from pathlib import Path

from emsmpc.errors import ConfigError
from emsmpc.models.lower_limb import LowerLimb


def write_urdf(leg: LowerLimb, path: str | Path, name: str = "emsmpc_leg5") -> Path:
    """Write ``leg.to_urdf(name)`` to ``path`` (its folder created); returns the path.
    ConfigError naming the path when it cannot be written."""
    out = Path(path)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(leg.to_urdf(name))
    except OSError as exc:
        raise ConfigError(f"cannot write the URDF to {str(out)!r}: {exc}") from None
    return out


__all__ = ["write_urdf"]
