"""The headline: one table and one plot from the other scripts' results.

Reads ``peers.json`` (emsmpc RTI against acados RTI when it was installed, do-mpc and a
hand-written Opti formulation, in the same run) and ``mpc_step.json`` (every emsmpc
controller) from the results folder
(their ``*_quick.json`` with ``--quick``), and writes ``headline.md`` (the table the
README shows) and ``headline.png``: the per-step time of each controller on K1 and L5
(median bar, p99 whisker, log scale) against the 20 ms sample period. Runs in a second;
a missing input is named in the table instead of failing.

    python benchmarks/headline.py [--quick] [--out DIR]
"""

from __future__ import annotations

import json
from pathlib import Path

from _common import script_parser

DEADLINE_MS = 20.0


def load(folder: Path, stem: str, quick: bool) -> dict | None:
    path = folder / f"{stem}{'_quick' if quick else ''}.json"
    return json.loads(path.read_text()) if path.exists() else None


def bars(peers: dict | None, steps: dict | None) -> dict[str, list[tuple[str, float, float]]]:
    """Per problem: (label, median ms, p99 ms) of each controller, emsmpc's first
    (``mpc_step.json``'s, then the RTI of the peers run), then the peers."""
    out: dict[str, list[tuple[str, float, float]]] = {"K1": [], "L5": []}
    if steps:
        for c in steps["cases"]:
            if "error" in c or c["problem"] not in out:
                continue
            out[c["problem"]].append((f"emsmpc {c['controller']}", c["solve_ms"]["median"],
                                      c["solve_ms"]["p99"]))
    if peers:
        for c in peers["cases"]:
            if c["problem"] not in out or c.get("outcome") != "completed":
                continue
            s = c["step_ms"]
            label = c["controller"]
            if label == "emsmpc RTI":  # the one measured in the same run as the peers
                label = "emsmpc RTI (peers run)"
            out[c["problem"]].append((label, s["median"], s["p99"]))
    return out


def _ratio(h: dict) -> str:
    r = h["ratio_median_step"]
    text = f"{r:.0f}x" if r >= 10 else f"{r:.2f}x"
    if h.get("ratio_is_lower_bound"):
        text = ">= " + text + " (peer hit Ipopt's wall-time limit)"
    return text


def table(peers: dict | None) -> list[str]:
    """The README's headline rows: each peer against emsmpc RTI, median step and RMSE."""
    if not peers:
        return ["(peers.json missing: run benchmarks/peers.py)"]
    lines = ["| problem | peer | peer step median | emsmpc RTI step median | peer / emsmpc "
             "| compute per sample median, peer / emsmpc | peer over 20 ms | RMSE deg peer / "
             "emsmpc (worst joint, same window) | emsmpc with the C step: step, per sample "
             "median |",
             "|---|---|---|---|---|---|---|---|---|"]
    cases = {(c["problem"], c["controller"]): c for c in peers["cases"]}
    for h in peers["headline"]:
        c = cases.get((h["problem"], h["peer"]), {})
        over = (f"{c['steps_over_20ms']}/{c['steps_after_warmup']}"
                if "steps_over_20ms" in c else "-")
        if "ratio_median_step" not in h:
            lines.append(f"| {h['problem']} | {h['peer']} | {h['peer_outcome']} | | | | | | |")
            continue
        ratio = _ratio(h)
        per_sample = "-"
        if "peer_median_per_sample_ms" in h:  # peers.json before the RTI split lacks it
            a, b = h["peer_median_per_sample_ms"], h["rti_median_per_sample_ms"]
            per_sample = f"{a:{'.1f' if a >= 10 else '.2f'}} / {b:.2f} ms"
        c_step = "-"
        if "c_step_median_step_ms_same_window" in h:  # peers.json with the C step case
            c_step = (f"{h['c_step_median_step_ms_same_window']:.2f}, "
                      f"{h['c_step_median_per_sample_ms_same_window']:.2f} ms")
        lines.append(
            f"| {h['problem']} | {h['peer']} | "
            f"{h['peer_median_step_ms']:{'.1f' if h['peer_median_step_ms'] >= 10 else '.2f'}} ms | "
            f"{h['rti_median_step_ms_same_window']:.2f} ms | {ratio} | {per_sample} | {over} | "
            f"{h['peer_rmse_deg_worst']:.2f} / {h['rti_rmse_deg_same_window_worst']:.2f} | "
            f"{c_step} |")
    lines += ["", "Step: the optimiser's time between measurement and command. emsmpc's and "
              "acados's RTI prepare the next QP (linearise, condense) after sending a "
              "command, so their step is the feedback phase; 'compute per sample' adds "
              "that preparation (for the Ipopt peers it is the step). The last column is "
              "the same emsmpc controller with its QP in the compiled C step, in the same "
              "run."]
    acados = peers.get("acados", {})
    if acados and not acados.get("available", True):
        lines += ["", f"{acados['reason']}: not in this run."]
    return lines


#: Bar colours: emsmpc's own controllers, acados, the other peers.
COLOURS = {"emsmpc": "tab:blue", "acados": "tab:orange"}


def plot(data: dict[str, list[tuple[str, float, float]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    for ax, (name, rows) in zip(axes, data.items(), strict=True):
        labels = [r[0] for r in rows]
        med = [r[1] for r in rows]
        p99 = [max(r[2], r[1]) for r in rows]
        colors = [COLOURS.get(lab.split()[0], "tab:gray") for lab in labels]
        x = range(len(rows))
        ax.bar(x, med, color=colors)
        ax.errorbar(x, med, yerr=[[0] * len(rows), [p - m for p, m in zip(p99, med,
                                                                             strict=True)]],
                    fmt="none", ecolor="black", capsize=3)
        ax.axhline(DEADLINE_MS, color="tab:red", ls="--", label="20 ms sample period")
        ax.set_yscale("log")
        ax.set_xticks(list(x))
        ax.set_xticklabels(labels, rotation=35, ha="right", fontsize=8)
        ax.set_title(f"{name}: per-step solve time (bar median, whisker p99)")
        ax.grid(axis="y", which="both", alpha=0.3)
    axes[0].set_ylabel("time per MPC step [ms]")
    from matplotlib.patches import Patch

    handles, _ = axes[0].get_legend_handles_labels()
    handles += [Patch(color=COLOURS["emsmpc"], label="emsmpc"),
                Patch(color=COLOURS["acados"], label="acados"),
                Patch(color="tab:gray", label="other peers")]
    axes[0].legend(handles=handles, loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = script_parser(__doc__)
    args = parser.parse_args()
    peers = load(args.out, "peers", args.quick)
    steps = load(args.out, "mpc_step", args.quick)
    stem = "headline_quick" if args.quick else "headline"
    lines = ["# Headline: emsmpc against the peers (closed loop, same run)", ""]
    if peers:
        m = peers["machine"]
        lines += [f"Machine: {m['processor']}, {m['platform']}; casadi {m['casadi']}.", ""]
    lines += table(peers)
    lines += ["", f"Every controller: `mpc_step.md`; plot: `{stem}.png`."]
    (args.out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    plot(bars(peers, steps), args.out / f"{stem}.png")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
