"""The online EMG path per sample: sample by sample and in blocks.

Four channels at 2000 Hz (two on the stimulated knee extensors, pulses at 50 Hz with
artefacts and M-waves; two on the flexors), synthetic EMG, the default settings
(3 ms blank, one-interval template, 30 Hz high-pass, 6 Hz low-pass, CEINMS activation
at 100 Hz). :meth:`EmgActivation.update` is timed per call, warm-up (the first 0.2 s)
excluded, for blocks of 1 (sample by sample), 10, 40 (one 50 Hz stimulation period) and
200 samples; the time per sample is the call's time over the block size. The offline
:func:`process_emg` of the whole recording is timed too (per sample).

Writes ``benchmarks/results/emg_rate.json``, ``emg_rate.md`` and ``emg_rate.png``;
``--quick`` (1 s of data, no figure) writes ``emg_rate_quick.*``.

    python benchmarks/emg_rate.py [--quick]
"""

from __future__ import annotations

import time

import numpy as np
from _common import machine_info, quantiles_ms, script_parser, write_results

from emsmpc.models import EmgChannel
from emsmpc.sensing import EmgActivation, process_emg, pulse_train
from emsmpc.sim.emg_sensors import SyntheticEmg

FS = 2000.0
BLOCKS = (1, 10, 40, 200)
CHANNELS = [EmgChannel("vl", "knee_extensors", 5e-4), EmgChannel("rf", "knee_extensors", 5e-4),
            EmgChannel("bf", "knee_flexors", 5e-4), EmgChannel("st", "knee_flexors", 5e-4)]


def recording(seconds: float):
    """(t, x (K, 4), pulses) of the benchmark."""
    t = np.arange(int(seconds * FS)) / FS
    a_v = 0.2 + 0.1 * np.sin(2 * np.pi * 0.5 * t)
    pulses = {"knee_extensors": pulse_train(0.0, seconds, 50.0)}
    gen = SyntheticEmg(["knee_extensors", "knee_flexors"], FS, seed=0)
    a = np.column_stack([a_v, a_v])
    x2 = gen.generate(t, a, np.full((t.size, 2), 0.3), pulses)
    x = np.column_stack([x2[:, 0], x2[:, 0], x2[:, 1], x2[:, 1]])  # two copies of each
    return t, x, pulses


def time_blocks(t, x, pulses, block: int) -> np.ndarray:
    """s per call of update on blocks of ``block`` samples (after the warm-up)."""
    emg = EmgActivation(CHANNELS, FS)
    emg.add_pulses(pulses)
    warm = int(0.2 * FS)
    out = []
    for k in range(0, t.size - block + 1, block):
        t0 = time.perf_counter()
        emg.update(t[k:k + block], x[k:k + block])
        dt = time.perf_counter() - t0
        if k >= warm:
            out.append(dt)
    return np.array(out)


def markdown(res: dict, path) -> None:
    lines = ["# Online EMG path per sample", "",
             f"{len(CHANNELS)} channels at {FS:g} Hz (2 stimulated at 50 Hz), "
             f"{res['seconds']:g} s; {res['machine']['platform']}", "",
             "| block (samples) | per call median ms | p99 ms | per sample median us | "
             "real-time factor (median) |", "|---|---|---|---|---|"]
    for r in res["blocks"]:
        per = 1e3 * r["call_ms"]["median"] / r["block"]
        lines.append(f"| {r['block']} | {r['call_ms']['median']:.3f} | {r['call_ms']['p99']:.3f} "
                     f"| {per:.1f} | {1e6 / FS / per:.0f}x |")
    lines += ["", f"Offline `process_emg` of the whole recording: "
              f"{res['offline_us_per_sample']:.2f} us per sample (zero-phase, all channels)."]
    path.write_text("\n".join(lines) + "\n")


def figure(res: dict, path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 3.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    blocks = [r["block"] for r in res["blocks"]]
    med = [1e3 * r["call_ms"]["median"] / r["block"] for r in res["blocks"]]
    p99 = [1e3 * r["call_ms"]["p99"] / r["block"] for r in res["blocks"]]
    ax.loglog(blocks, med, "o-", label="median")
    ax.loglog(blocks, p99, "s--", label="p99")
    ax.axhline(1e6 / FS, color="k", lw=0.8, label=f"one sample at {FS:g} Hz")
    ax.set_xlabel("block size (samples per update)")
    ax.set_ylabel("time per sample (us)")
    ax.set_title("EmgActivation.update, 4 channels, 2 stimulated", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120)


def main() -> None:
    args = script_parser(__doc__).parse_args()
    seconds = 1.0 if args.quick else 10.0
    t, x, pulses = recording(seconds)
    rows = []
    for block in BLOCKS:
        calls = time_blocks(t, x, pulses, block)
        rows.append({"block": block, "call_ms": quantiles_ms(calls)})
    t0 = time.perf_counter()
    process_emg(t, x, CHANNELS, pulses=pulses)
    offline = (time.perf_counter() - t0) / t.size
    res = {"machine": machine_info(), "quick": args.quick, "seconds": seconds,
           "fs_hz": FS, "channels": len(CHANNELS), "blocks": rows,
           "offline_us_per_sample": 1e6 * offline}
    args.out.mkdir(parents=True, exist_ok=True)
    write_results(res, args.out, "emg_rate", args.quick, markdown)
    if not args.quick:
        figure(res, args.out / "emg_rate.png")


if __name__ == "__main__":
    main()
