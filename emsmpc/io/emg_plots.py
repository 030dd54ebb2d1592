"""Plot of a processed EMG recording (``emg.png``).

Two panels per channel: the raw samples and the blanked, template-cleaned ones (mV);
the volitional excitation, the evoked envelope (both / MVC) and the channel's
activation. Needs matplotlib (``pip install "emsmpc[plots]"``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from emsmpc.io.solution_plots import _finish, _layout, _legend, _save, group_label
from emsmpc.sensing.emg import EmgResult


def emg_figure(res: EmgResult, title: str = "EMG") -> Any:
    """The figure of ``emg.png`` (module docstring)."""
    fig, axes, cells = _layout([1.5, 1.3] * len(res.channels))
    for c, ch in enumerate(res.channels):
        ax, ay = axes[2 * c], axes[2 * c + 1]
        (hr,) = ax.plot(res.t, 1e3 * res.raw[:, c], color="0.7", lw=0.5)
        (hc,) = ax.plot(res.t, 1e3 * res.cleaned[:, c], color="tab:blue", lw=0.5)
        clean = res.cleaned[:, c]
        lim = 1e3 * 6.0 * max(float(np.std(clean)), 1e-12)
        ax.set_ylim(-lim, lim)  # the artefacts leave the axis: the volitional EMG shows
        ax.set_ylabel("EMG (mV)")
        ax.set_title(f"{ch.name} ({group_label(ch.group)}), MVC {ch.mvc:.3g}", fontsize=9,
                     loc="left")
        _legend(cells[2 * c], [(hr, "raw (artefacts clipped by the axis)"),
                               (hc, "blanked, templates removed")])
        (he,) = ay.plot(res.t, res.excitation[:, c], color="tab:green", lw=1.2)
        (hv,) = ay.plot(res.t, res.evoked_excitation[:, c], color="tab:red", lw=0.8,
                        alpha=0.7)
        (ha,) = ay.plot(res.activation.t, res.activation.a[:, c], color="k", lw=1.2)
        top = max(1.05, float(np.max(res.evoked_excitation[:, c])) * 1.05)
        ay.set_ylim(-0.02, min(top, 5.0))
        ay.set_ylabel("/ MVC")
        _legend(cells[2 * c + 1], [(he, "volitional excitation (envelope)"),
                                   (hv, "evoked envelope"), (ha, "activation")])
    return _finish(fig, axes, res.t, title)


def plot_emg(res: EmgResult, path: str | Path, title: str = "EMG") -> Path:
    """Write ``emg.png`` (module docstring); returns the path."""
    return _save(emg_figure(res, title), path)


__all__ = ["emg_figure", "plot_emg"]
