"""Do the tests notice a broken safety path? A small mutation run of hand-chosen mutants.

Not a timing: each mutant is one edit to a safety path of the package (the limiter, the
RoM guard, the measurement checks, the fallbacks, the estimator's bounds, the runner's
limiter and staleness stop, the device's last checks), with the reason it matters. For
each one the script patches a temporary copy of the repository (the real files are never
edited), runs the fast tests that cover that file against the copy, and records whether
some test failed (killed) or all passed (survived). A mutant whose snippet is not found
(the file changed) is reported as "not applied", never silently skipped.

The copy is imported instead of the editable install: pytest runs with PYTHONPATH set to
the copy (the path finder comes before the editable finder in ``sys.meta_path``), and
each run first checks that ``emsmpc`` resolves inside the copy. A baseline run of every
test group on the unmutated copy must pass, or the run stops.

Usage:
    python benchmarks/safety_mutants.py [--only ID ... [--update]] [--timeout S]

Writes benchmarks/results/safety_mutants.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

#: The fast tests that cover each mutated file (run with -m "not slow" -x -q).
TESTS = {
    "emsmpc/controllers/safety.py": ["tests/controllers/test_safety.py",
                                     "tests/controllers/test_limiter_property.py",
                                     "tests/controllers/test_safety_mutants.py"],
    "emsmpc/controllers/receding.py": ["tests/controllers/test_reset_and_inputs.py",
                                       "tests/controllers/test_controllers.py",
                                       "tests/sim/test_data_gaps.py"],
    "emsmpc/controllers/estimation.py": ["tests/controllers/test_estimation.py",
                                         "tests/controllers/test_reset_and_inputs.py"],
    "emsmpc/runtime/runner.py": ["tests/runtime/test_runner.py",
                                 "tests/runtime/test_session_end.py",
                                 "tests/runtime/test_runner_limiter.py"],
    "emsmpc/devices/backend.py": ["tests/devices/test_state_machine.py",
                                  "tests/devices/test_simulated.py"],
    "emsmpc/devices/limits.py": ["tests/devices/test_simulated.py",
                                 "tests/devices/test_state_machine.py",
                                 "tests/devices/test_limits_mutants.py"],
}


@dataclass(frozen=True)
class Mutant:
    """One edit: in ``file`` the unique ``snippet`` becomes ``replacement``.

    ``why``: what it breaks for the person. ``equivalent``: for a mutant known to change
    nothing observable, the argument (a survivor then needs no test)."""

    id: str
    file: str
    snippet: str
    replacement: str
    why: str
    equivalent: str = ""


S, R, E = ("emsmpc/controllers/safety.py", "emsmpc/controllers/receding.py",
           "emsmpc/controllers/estimation.py")
N, B, L = "emsmpc/runtime/runner.py", "emsmpc/devices/backend.py", "emsmpc/devices/limits.py"

MUTANTS: tuple[Mutant, ...] = (
    # -- the limiter (controllers/safety.py) --
    Mutant("S1-rate", S, "u = np.minimum(self._static(req), prev + self.limits.du_max)",
           "u = self._static(req)", "no rate limit: 0 -> u_cap in one sample"),
    Mutant("S2-cap", S, "return np.minimum(np.maximum(u, 0.0), self._ceiling)",
           "return np.maximum(u, 0.0)", "no upper bound: u_cap, device cap, electrodes"),
    Mutant("S3-nan", S, "u = np.where(np.isfinite(u), u, 0.0)", "u = u",
           "a NaN request is not zeroed"),
    Mutant("S4-rom-nonfinite", S, "stopped |= ~np.isfinite(qg)", "stopped = stopped",
           "a non-finite angle does not stop the groups on its joint"),
    Mutant("S5-rom-margin", S, "above = qg > self.q_max[self.group_joint] + m",
           "above = qg > self.q_max[self.group_joint] + 10 * m",
           "the RoM guard acts 10 margins too late above q_max"),
    Mutant("S6-rom-sign", S,
           "(above & (self.group_sign > 0)) | (below & (self.group_sign < 0))",
           "(above & (self.group_sign < 0)) | (below & (self.group_sign > 0))",
           "the guard stops the group that pulls back instead of the one pushing on"),
    Mutant("S7-age-future", S, "if abs(age) > self.limits.max_age_s:",
           "if age > self.limits.max_age_s:",
           "a measurement stamped in the future is accepted"),
    Mutant("S8-speed-sign", S, "fast = np.abs(qd) > self.limits.max_speed_rad_s",
           "fast = qd > self.limits.max_speed_rad_s",
           "an implausible negative speed is accepted"),
    Mutant("S9-rom-plausible", S, "out = (q > self.q_max + p) | (q < self.q_min - p)",
           "out = (q > self.q_max + p)", "an implausible angle below q_min is accepted"),
    Mutant("S10-qd-finite", S,
           "if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):",
           "if not np.all(np.isfinite(q)):", "a NaN rate is accepted"),
    Mutant("S11-ramp", S, "target = prev - self.limits.ramp_rate", "target = prev",
           "the ramp down never goes down"),
    Mutant("S12-charge", S,
           "cap_charge = _largest_u_within(self.max_charge_uc, lambda u: units(u)[2])",
           "cap_charge = 1.0", "the charge-per-phase limit is not in u_cap"),
    Mutant("S13-ceiling", S, "self._ceiling = np.minimum(np.clip(c, 0.0, 1.0), self.u_cap)",
           "self._ceiling = np.clip(c, 0.0, 1.0)", "a ceiling can raise the output above u_cap"),
    # -- the controller's safety paths (controllers/receding.py) --
    Mutant("R1-rom-only-ok", R,
           "if reason not in (FallbackReason.INVALID_MEASUREMENT, "
           "FallbackReason.STALE_MEASUREMENT):",
           "if status is Status.OK:",
           "issue 30 finding 8a: the RoM guard only on a fresh plan, not on a shifted one"),
    Mutant("R2-no-predict", R, "        if predict:\n", "        if False:\n",
           "issue 30 finding 8b: a rejected sample does not advance the estimate"),
    Mutant("R3-sent-request", R, "self._sent.append(np.asarray(u, dtype=float).copy())",
           "self._sent.append(np.asarray(u_request, dtype=float).copy())",
           "issue 30 finding 8c: the estimator is fed the request, not what was sent"),
    Mutant("R4-no-limit", R, "u, limited = self.safety.limit(u_request, self.u_last)",
           "u, limited = np.asarray(u_request, float), np.zeros(len(self.u_last), bool)",
           "the controller's command bypasses the limiter"),
    Mutant("R5-rejected-plan", R, "if use_plan and np.all(np.isfinite(u)):",
           "if np.all(np.isfinite(u)):",
           "a rejected measurement stimulates from the shifted plan instead of ramping"),
    Mutant("R6-never-late", R, "late = elapsed > self.deadline_s", "late = False",
           "a plan that missed its deadline is applied as if on time"),
    Mutant("R7-failed-used", R, "fresh = plan.success and bool(np.all(np.isfinite(plan.u)))",
           "fresh = bool(np.all(np.isfinite(plan.u)))", "a failed solve's plan is applied"),
    Mutant("R8-shift", R, "self._fallback = plan.u[1:].copy()",
           "self._fallback = plan.u[0:].copy()",
           "the shifted plan is one stage out of step with time"),
    Mutant("R9-not-finite", R, "        if not plan.finite:\n", "        if False:\n",
           "a non-finite linearisation falls back on the plan along the failed trajectory"),
    Mutant("R10-comfort-ramp", R,
           "if self.comfort is not None and status in (Status.OK, Status.FALLBACK_SHIFTED):",
           "if self.comfort is not None:",
           "a ramp down is held at the recruitment threshold by the comfort hold"),
    # -- the estimator (controllers/estimation.py) --
    Mutant("E1-reset-volitional", E,
           "        self._gap = 0\n        self._a_vol = np.zeros(self.model.n_stim)\n",
           "        self._gap = 0\n",
           "issue 30 finding 4: reset keeps the last volitional activation"),
    Mutant("E2-correct-unbounded", E, "self._z = np.clip(z_new, self._z_min, self._z_max)",
           "self._z = z_new", "a correction may leave the RoM and speed bounds"),
    Mutant("E3-never-hold", E,
           "return self.coast_samples is not None and self._gap + 1 > self.coast_samples",
           "return False", "a long gap is predicted open loop forever (never held)"),
    Mutant("E4-no-reinit", E,
           "if gap > 0 and self.coast_samples is not None and gap >= self.coast_samples:",
           "if False:", "after a held gap q, qd are not re-initialised from the measurement"),
    Mutant("E5-predict-unbounded", E, "self._z = np.clip(z_next, self._z_min, self._z_max)",
           "self._z = z_next", "a prediction may leave the RoM and speed bounds"),
    Mutant("E6-volitional-forever", E,
           "if n is not None and self._vol_age >= n and np.any(self._a_vol):",
           "if False:",
           "issue 30 finding 4: a volitional value without EMG is kept forever"),
    # -- the runner (runtime/runner.py): short snippets, the file is being changed --
    Mutant("N1-stale", N, "not age <= self.settings.max_sensor_age_s",
           "not age <= 1e9", "a stale sensor does not stop the session"),
    Mutant("N2-runner-limit", N, "limit_command(self.safety, ",
           "(lambda s, c, *a: (c, np.zeros(np.size(c.u), bool)))(self.safety, ",
           "issue 30 finding 1: the runner sends what the controller returned, unlimited"),
    Mutant("N3-operator-stop", N, "raise _StopError(*self._request)", "pass",
           "an operator's stop request is ignored"),
    # -- the device's last checks (devices/backend.py, devices/limits.py) --
    Mutant("B1-stopped-sends", B, "raise DeviceError(self._stopped_message())", "pass",
           "a stopped device sends again without a deliberate restart"),
    Mutant("B2-limits-above-device", B,
           "limits.device_limits(self.profile)  # ConfigError if above the device maxima",
           "pass", "limits above the device maxima are accepted"),
    Mutant("L1-u-finite", L, "if not (math.isfinite(v) and 0.0 <= v <= 1.0):",
           "if not (0.0 <= v <= 1.0):", "u's finiteness is not checked explicitly",
           equivalent="NaN fails both comparisons and inf fails v <= 1.0, so every "
                      "non-finite u is still refused: nothing observable changes"),
    Mutant("L2-negative-units", L, "if not (math.isfinite(v) and 0.0 <= v <= top):",
           "if not (math.isfinite(v) and v <= top):",
           "a negative current, pulse width or charge is accepted"),
    Mutant("L3-units-of-u", L, "_within(arr, f\"{name} of u\", unit, top, config, device)",
           "pass", "the device units of u are not checked against the limits"),
    Mutant("L4-mode", L, "if config.mode != profile.mode:", "if False:",
           "a config in another mode than the device's is accepted"),
    Mutant("L5-duplicate-channels", L, "if len(set(channels)) != len(channels):",
           "if False:", "two groups on one channel are accepted"),
)

#: The mutant that must be killed: proves the copy, not the editable install, is tested.
CANARY = "S1-rate"


@dataclass
class Outcome:
    id: str
    file: str
    why: str
    status: str  # killed | survived | not_applied | timeout
    seconds: float
    detail: str = ""
    equivalent: str = ""


def _copy(dst: Path) -> None:
    ignore = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.pyc", "emsmpc-out",
                                    ".pytest_cache", ".ruff_cache", "results", "*.egg-info",
                                    ".hypothesis")
    shutil.copytree(ROOT, dst, ignore=ignore, symlinks=True)


def _env(copy: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(copy), str(copy / "tests")])
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _check_import(copy: Path) -> None:
    out = subprocess.run([sys.executable, "-c", "import emsmpc; print(emsmpc.__file__)"],
                         cwd=copy, env=_env(copy), capture_output=True, text=True, check=True)
    where = Path(out.stdout.strip()).resolve()
    if copy.resolve() not in where.parents:
        raise SystemExit(f"emsmpc resolves to {where}, not inside the copy {copy}: the "
                         "editable install shadows it")


def _pytest(copy: Path, tests: list[str], timeout: float) -> tuple[str, str]:
    cmd = [sys.executable, "-m", "pytest", *tests, "-m", "not slow", "-x", "-q",
           "-p", "no:cacheprovider", "--no-header", "-rf"]
    try:
        run = subprocess.run(cmd, cwd=copy, env=_env(copy), capture_output=True, text=True,
                             timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", f"no verdict within {timeout:g} s"
    lines = [x for x in run.stdout.splitlines() if x.strip()]
    tail = lines[-1] if lines else run.stderr.strip()[-200:]
    failed = [x for x in run.stdout.splitlines() if x.startswith(("FAILED", "ERROR"))]
    if run.returncode == 0:
        return "survived", tail
    detail = failed[0] if failed else tail
    return "killed", detail[:300]


def run(mutants: tuple[Mutant, ...], timeout: float) -> list[Outcome]:
    outcomes: list[Outcome] = []
    with tempfile.TemporaryDirectory(prefix="emsmpc-mutants-") as tmp:
        copy = Path(tmp) / "repo"
        _copy(copy)
        _check_import(copy)
        groups = sorted({tuple(TESTS[m.file]) for m in mutants})
        for tests in groups:  # the unmutated copy must pass every group
            status, detail = _pytest(copy, list(tests), timeout)
            print(f"baseline {' '.join(tests)}: {status} ({detail})", flush=True)
            if status != "survived":
                raise SystemExit(f"baseline failed on the unmutated copy: {detail}")
        for m in mutants:
            path = copy / m.file
            original = path.read_text()
            count = original.count(m.snippet)
            t0 = time.perf_counter()
            if count != 1:
                outcomes.append(Outcome(m.id, m.file, m.why, "not_applied", 0.0,
                                        f"snippet found {count} times", m.equivalent))
                print(f"{m.id}: not applied (snippet found {count} times)", flush=True)
                continue
            path.write_text(original.replace(m.snippet, m.replacement))
            try:
                status, detail = _pytest(copy, TESTS[m.file], timeout)
            finally:
                path.write_text(original)
            outcomes.append(Outcome(m.id, m.file, m.why, status, time.perf_counter() - t0,
                                    detail, m.equivalent))
            print(f"{m.id}: {status} in {time.perf_counter() - t0:.1f} s ({detail})",
                  flush=True)
    canary = next((o for o in outcomes if o.id == CANARY), None)
    if canary is not None and canary.status != "killed":
        raise SystemExit(f"the canary {CANARY} was not killed ({canary.status}): the "
                         "mutated copy is not what the tests import")
    return outcomes


def _markdown(outcomes: list[Outcome], notes: dict[str, str]) -> str:
    counts = {s: sum(o.status == s for o in outcomes)
              for s in ("killed", "survived", "not_applied", "timeout")}
    lines = [
        "# Safety mutants",
        "",
        "`benchmarks/safety_mutants.py`: hand-chosen mutants on the safety paths, each run "
        "against the fast tests of its file on a temporary copy (`-m 'not slow' -x -q`).",
        "",
        f"{len(outcomes)} mutants: {counts['killed']} killed, {counts['survived']} survived, "
        f"{counts['not_applied']} not applied, {counts['timeout']} timed out.",
        "",
        "| mutant | file | what it breaks | result | killed by / note |",
        "|---|---|---|---|---|",
    ]
    for o in outcomes:
        note = o.detail if o.status == "killed" else (o.equivalent or notes.get(o.id, o.detail))
        note = note.replace("|", "\\|")
        lines.append(f"| {o.id} | `{o.file}` | {o.why} | {o.status} | {note} |")
    survivors = [o for o in outcomes if o.status != "killed"]
    lines += ["", "## Survivors", ""]
    if not survivors:
        lines.append("None.")
    for o in survivors:
        why = (f"equivalent: {o.equivalent}" if o.equivalent
               else notes.get(o.id, "no test notices it yet"))
        lines.append(f"- **{o.id}** ({o.status}): {why}")
    return "\n".join(lines) + "\n"


#: Why a survivor survives, for mutants that are not equivalent (filled from the runs).
SURVIVOR_NOTES: dict[str, str] = {
    "N2-runner-limit": "issue 30 finding 1, the runner's own limiter: no test in "
                       "tests/runtime/test_runner.py or test_session_end.py drives a raw "
                       "(unlimited) controller through Runner; "
                       "tests/runtime/test_runner_limiter.py (a raw controller through "
                       "Runner gets limited) is in its group for the rerun",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", metavar="ID", help="run only these mutants")
    ap.add_argument("--timeout", type=float, default=600.0, metavar="S",
                    help="per test run, s (default: %(default)g)")
    ap.add_argument("--update", action="store_true",
                    help="merge into the last results instead of replacing them (with --only)")
    args = ap.parse_args(argv)
    mutants = MUTANTS if not args.only else tuple(m for m in MUTANTS if m.id in args.only)
    unknown = set(args.only or ()) - {m.id for m in MUTANTS}
    if unknown:
        raise SystemExit(f"unknown mutants {sorted(unknown)}")
    outcomes = run(mutants, args.timeout)
    path = RESULTS / "safety_mutants.json"
    if args.update and path.exists():  # rerun some: keep the others' last outcomes
        fresh = {o.id: o for o in outcomes}
        old = [Outcome(**o) for o in json.loads(path.read_text())["mutants"]]
        order = [m.id for m in MUTANTS]
        merged = {o.id: o for o in old if o.id in order} | fresh
        outcomes = sorted(merged.values(), key=lambda o: order.index(o.id))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "safety_mutants.json").write_text(json.dumps(
        {"mutants": [asdict(o) for o in outcomes], "tests": TESTS}, indent=2) + "\n")
    (RESULTS / "safety_mutants.md").write_text(_markdown(outcomes, SURVIVOR_NOTES))
    print(f"{RESULTS / 'safety_mutants.md'} written")
    return 0


if __name__ == "__main__":
    sys.exit(main())
