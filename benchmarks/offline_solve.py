"""Cost and agreement of the offline problem across transcriptions and solvers.

For each case (problem, transcription, solver, ``expand``) an ``OfflineOptimizer`` is
built and solved from the reference guess; measured separately:

- build: the problem factory (``model.build_time_s`` of the LegModel), the
  transcription (``transcription.build_time_s``) and the solver
  (``solver.build_time_s``, CasADi's nlpsol: derivatives, and the MX -> SX expansion
  when ``expand``);
- cold solves from the reference guess (up to 3; min / median / max), each with its
  iterations, status, success, objective, process CPU time (user and system) and the
  wall time CasADi spent in the NLP functions (the ``t_wall_nlp_*`` entries of the
  solver's stats; the rest is the solver's own linear algebra and bookkeeping); for
  Ipopt also its timing statistics (``print_timing_statistics``, parsed from the
  output file): factorisation, back-solves, function evaluations;
- one warm-started re-solve from the first cold solution (primal and dual values);
- agreement: tracking RMSE per joint (deg), and against the case's reference (Ipopt,
  same problem and transcription, ``expand=True``) the relative objective difference
  and the largest differences in q (deg) and u.

Cases: K1 over one period (5 s, N = 250), {ms, collocation} x {ipopt, fatrop, sqp
with qpoases} x expand {False, True}, plus sqp with qrqp (the package's default QP
solver) with expand; L5 over 1 s (N = 50) by collocation with ipopt and fatrop, and by
multiple shooting with the RK4 substeps :func:`default_substeps` asks for (measured
and reported) with fatrop once, without expand (with expand the build grew past 7 GB
in 140 s and was stopped by hand).

Each case runs in its own process with a wall-clock limit and an address-space limit
(8 GB): a case that fails to build is recorded with its error text, a solve that does
not converge with its status, a case that exceeds its limit with the phase it was in
(for sqpmethod an iteration callback records how far it got), and solver warnings
(e.g. NaN in the constraints) are collected from the process's output. Once a case's
cold solves have used its solve budget, the remaining repetitions are dropped and the
output says so.

Threads: run with ``OMP_NUM_THREADS=1``. Each case's process gets OMP_NUM_THREADS=1
unless it is already set (the value in effect is recorded): on a 2-core machine
MUMPS/OpenBLAS with 2 threads spent much of its time in system calls.

Writes ``benchmarks/results/offline_solve.json`` and ``offline_solve.md``; ``--quick``
(K1 over 0.2 s, ipopt and fatrop, one repetition) writes ``offline_solve_quick.*``.

    OMP_NUM_THREADS=1 python benchmarks/offline_solve.py [--quick]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import casadi as ca
import numpy as np
from _common import machine_info

from emsmpc.ocp import problems
from emsmpc.ocp.integrators import default_substeps, stiffness
from emsmpc.ocp.offline import OfflineOptimizer
from emsmpc.ocp.solvers import FatropOptions, IpoptOptions, SqpOptions
from emsmpc.ocp.transcription import TranscriptionOptions, transcribe

RESULTS = Path(__file__).resolve().parent / "results"
FACTORIES = {"K1": problems.k1, "L5": problems.l5}
MEMORY_LIMIT_BYTES = 8 * 1024**3  # address space of each case's process
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
IPOPT_LOG = "ipopt_timing.txt"


@dataclass(frozen=True)
class Case:
    """One transcription x solver of one problem, and how long it may take."""

    problem: str
    duration: float  # s
    scheme: str  # "ms" or "collocation"
    solver: str  # "ipopt", "fatrop" or "sqp"
    expand: bool
    qpsol: str | None = None  # sqp only
    substeps: int | None = None  # ms only; None = default_substeps
    reps: int = 3  # cold solves at most
    solve_budget_s: float = 30.0  # no further cold solve once this would be exceeded
    limit_s: float = 240.0  # wall clock of the whole case (build and solves); killed beyond
    print_iterations: bool = False  # fatrop only: its iteration log, to see how far it got
    note: str = ""

    @property
    def label(self) -> str:
        solver = f"{self.solver}/{self.qpsol}" if self.qpsol else self.solver
        return f"{self.problem} {self.scheme} {solver} {'expand' if self.expand else 'MX'}"


def full_cases() -> list[Case]:
    cases = []
    for scheme in ("ms", "collocation"):
        for expand in (True, False):
            cases.append(Case("K1", 5.0, scheme, "ipopt", expand))
            cases.append(Case("K1", 5.0, scheme, "fatrop", expand))
        for expand in (True, False):
            cases.append(Case(
                "K1", 5.0, scheme, "sqp", expand, qpsol="qpoases", reps=1, limit_s=40.0,
                note="one solve within 40 s (in a trial run before this one qpoases took "
                     "748 s for 2 SQP iterations here)",
            ))
        cases.append(Case(
            "K1", 5.0, scheme, "sqp", True, qpsol="qrqp", reps=1, limit_s=45.0,
            note="the package's default QP solver, one solve within 45 s",
        ))
    cases += [
        Case("L5", 1.0, "collocation", "fatrop", True, solve_budget_s=40.0, limit_s=200.0),
        Case("L5", 1.0, "collocation", "ipopt", True, solve_budget_s=50.0, limit_s=200.0,
             note="cold repetitions limited by the 50 s solve budget"),
        Case("L5", 1.0, "ms", "fatrop", False, reps=1, limit_s=150.0, print_iterations=True,
             note="RK4 substeps from default_substeps; MX (expand=True grew past 7 GB "
                  "while building); one solve"),
    ]
    return cases


def quick_cases() -> list[Case]:
    return [
        Case("K1", 0.2, scheme, solver, True, reps=1, limit_s=120.0)
        for scheme in ("ms", "collocation") for solver in ("ipopt", "fatrop")
    ]


# ---------------------------------------------------------------------------------------
# One case, in its own process


class IterationLog(ca.Callback):
    """nlpsol iteration callback: counts iterations and keeps the last objective, and
    hands them to ``on_iter`` (so a case stopped by its time limit says how far it got)."""

    def __init__(self, n_w: int, n_g: int, n_p: int, on_iter) -> None:
        ca.Callback.__init__(self)
        self.dims = {"x": n_w, "lam_x": n_w, "g": n_g, "lam_g": n_g, "p": n_p, "lam_p": n_p,
                     "f": 1}
        self.on_iter = on_iter
        self.count = 0
        self.construct("iteration_log", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.dims[ca.nlpsol_out(i)], 1)

    def eval(self, arg):
        self.count += 1
        self.on_iter(self.count - 1, float(arg[ca.nlpsol_out().index("f")]))  # 0: the guess
        return [0]


def solver_options(case: Case, workdir: Path, callback: IterationLog | None):
    if case.solver == "ipopt":
        return IpoptOptions(expand=case.expand, raw={
            "print_timing_statistics": "yes", "output_file": str(workdir / IPOPT_LOG),
            "file_print_level": 3,
        })
    if case.solver == "fatrop":
        return FatropOptions(expand=case.expand, print_level=5 if case.print_iterations else 0)
    raw = {"iteration_callback": callback} if callback is not None else {}
    return SqpOptions(qpsol=case.qpsol or "qrqp", expand=case.expand, raw=raw)


class Recorder:
    """The case's record, rewritten (atomically) after every phase."""

    def __init__(self, path: Path, progress, label: str) -> None:
        self.path, self.progress, self.label = path, progress, label
        self.t0 = time.perf_counter()
        self.rec: dict = {"label": label, "phase": "start"}

    def save(self) -> None:
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.rec))
        os.replace(tmp, self.path)

    def phase(self, name: str) -> None:
        self.rec["phase"] = name
        self.rec["phase_started_s"] = time.perf_counter() - self.t0
        self.save()

    def say(self, text: str) -> None:
        self.progress.write(f"  [{time.perf_counter() - self.t0:6.1f} s] {self.label}: {text}\n")
        self.progress.flush()


def timed_solve(opt: OfflineOptimizer, warm_start=None) -> tuple[object, dict]:
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    sol = opt.solve(warm_start=warm_start)
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    stats = opt.solver._solver.stats()  # the nlpsol's own stats, for the time split
    t_wall = {k: float(v) for k, v in stats.items() if k.startswith("t_wall_")}
    fun_s = sum(v for k, v in t_wall.items() if k.startswith("t_wall_nlp_"))
    its = stats.get("iterations")  # Ipopt: per-iteration record, incl. the Hessian shift
    reg = list(its.get("regularization_size", [])) if isinstance(its, dict) else []
    row = {
        "time_s": sol.solve_time_s,
        "iterations": sol.iterations,
        "status": sol.status,
        "success": sol.success,
        "objective": sol.objective,
        "cpu_user_s": r1.ru_utime - r0.ru_utime,
        "cpu_sys_s": r1.ru_stime - r0.ru_stime,
        "nlp_functions_s": fun_s,
        "t_wall": t_wall,
    }
    if reg:
        row["regularized_iterations"] = int(sum(v > 0 for v in reg))
        row["max_regularization"] = float(max(reg))
    return sol, row


def run_case(case: Case, workdir: Path, progress) -> None:
    rc = Recorder(workdir / "record.json", progress, case.label)
    rec = rc.rec
    rec["case"] = asdict(case)
    rc.phase("problem")
    t0 = time.perf_counter()
    pr = FACTORIES[case.problem]()
    rec["build_s"] = {"problem": time.perf_counter() - t0, "model": pr.model.build_time_s}
    topts = TranscriptionOptions(scheme=case.scheme, substeps=case.substeps)

    callback = None
    if case.solver == "sqp":  # sizes of the NLP for the callback's inputs
        N = round(case.duration / pr.dt)
        probe = transcribe(pr, N, topts)

        def on_iter(n: int, f: float) -> None:
            rec["live"] = {"phase": rec["phase"], "iterations": n, "objective": f,
                           "elapsed_s": time.perf_counter() - rc.t0}
            rc.save()

        callback = IterationLog(probe.n_w, probe.lbg.size, probe.nlp["p"].numel(), on_iter)
    rc.phase("build")
    rc.say("building")
    try:
        opt = OfflineOptimizer(pr, case.duration, topts,
                               solver_options(case, workdir, callback))
    except Exception as exc:  # recorded, the case is skipped
        rec["error"] = f"{type(exc).__name__}: {exc}"
        rc.phase("build failed")
        rc.say(f"build FAILED: {rec['error'].splitlines()[0]}")
        return
    tr = opt.transcription
    rec["build_s"].update({
        "transcription": tr.build_time_s,
        "solver": opt.solver.build_time_s,
        "optimizer_total": opt.build_time_s,
    })
    rec["size"] = {"N": opt.N, "n_w": tr.n_w, "n_g": int(tr.lbg.size),
                   "substeps": tr.substeps}
    rc.say(f"built: transcription {tr.build_time_s:.2f} s, solver {opt.solver.build_time_s:.2f}"
           f" s (N {opt.N}, n_w {tr.n_w})")

    cold: list[dict] = []
    rec["cold"] = cold
    first = None
    for i in range(case.reps):
        spent = sum(r["time_s"] for r in cold)
        if cold and spent + cold[-1]["time_s"] > case.solve_budget_s:
            rec["repetitions_dropped"] = (
                f"{case.reps - i} of {case.reps} cold solves dropped: {spent:.1f} s spent, "
                f"budget {case.solve_budget_s:g} s"
            )
            rc.say(rec["repetitions_dropped"])
            break
        rc.phase(f"cold solve {i + 1}")
        sol, row = timed_solve(opt)
        cold.append(row)
        if first is None:
            first = sol
        rc.save()
        rc.say(f"cold {i + 1}/{case.reps}: {row['time_s']:.2f} s, {row['iterations']} it, "
               f"{row['status']}{'' if row['success'] else ' (FAILED)'}")
    rec["rmse_deg"] = first.rmse_deg()
    rec["solution"] = {"q": first.q.tolist(), "u": first.u.tolist()}  # for the comparisons
    if np.all(np.isfinite(first.w)):
        rc.phase("warm solve")
        _, row = timed_solve(opt, warm_start=first)
        rec["warm"] = row
        rc.say(f"warm: {row['time_s']:.2f} s, {row['iterations']} it, {row['status']}")
    else:
        rec["warm"] = None
        rec["warm_skipped"] = "the cold solution is not finite"
    if case.solver == "ipopt":
        blocks = parse_ipopt_timing((workdir / IPOPT_LOG).read_text())
        for row, block in zip([*cold, rec["warm"]], blocks, strict=False):
            if row is not None:
                row["ipopt_timing"] = block
    rc.phase("done")


TIMING_LINE = re.compile(
    r"^\s*(\S[^.:]*?)\.*:\s*([-\d.]+) \(sys:\s*([-\d.]+) wall:\s*([-\d.]+)\)"
)


def parse_ipopt_timing(text: str) -> list[dict]:
    """Ipopt's timing statistics, one dict per solve: name -> {cpu, sys, wall} s (the
    timers that stayed at zero left out)."""
    blocks = []
    for part in text.split("Timing Statistics:")[1:]:
        block = {}
        for line in part.splitlines():
            m = TIMING_LINE.match(line)
            if m:
                cpu, sys_, wall = (float(m.group(k)) for k in (2, 3, 4))
                if cpu or sys_ or wall:
                    block[m.group(1).strip()] = {"cpu": cpu, "sys": sys_, "wall": wall}
            elif line.startswith("EXIT"):
                break
        blocks.append(block)
    return blocks


def _unbuffer_c_stdout() -> None:
    """C stdio unbuffered, so a solver's iteration log reaches the file before a kill."""
    try:
        libc = ctypes.CDLL(None)
        libc.setvbuf(ctypes.c_void_p.in_dll(libc, "stdout"), None, 2, 0)  # 2 = _IONBF
    except (OSError, ValueError, AttributeError):
        pass


def child_main(case_json: str, workdir: Path) -> None:
    """Entry of a case's process: progress to the original stdout, everything the solvers
    print to ``log.txt`` (read back by the parent for warnings)."""
    progress = os.fdopen(os.dup(1), "w")
    log = os.open(workdir / "log.txt", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(log, 1)
    os.dup2(log, 2)
    _unbuffer_c_stdout()
    run_case(Case(**json.loads(case_json)), workdir, progress)


# ---------------------------------------------------------------------------------------
# The parent: cases one after another, each in its own process


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    return env


MESSAGE = re.compile(r"warning|error|exception|nan detected|inf detected", re.IGNORECASE)
TIMESTAMP = re.compile(r"^CasADi - \d{4}-\d\d-\d\d \d\d:\d\d:\d\d ")


def solver_messages(log: Path, keep: int = 6) -> list[str]:
    """Distinct warning/error lines a case's process printed, with their counts."""
    if not log.exists():
        return []
    counts: dict[str, int] = {}
    for line in log.read_text(errors="replace").splitlines():
        if MESSAGE.search(line):
            text = TIMESTAMP.sub("", line.strip())
            text = re.sub(r"\(row \d+, col \d+\)", "(row ., col .)", text)
            counts[text] = counts.get(text, 0) + 1
    return [f"{n} x {t}" for t, n in list(counts.items())[:keep]]


ITERATION_LINE = re.compile(r"^\s*(\d+)\s+([-+]?\d\.\d+e[-+]\d+)\s+(\d\.\d+e[-+]\d+)")


def last_iteration(log: Path) -> dict | None:
    """The last line of an Ipopt-style iteration log (iteration, objective, inf_pr)."""
    if not log.exists():
        return None
    last = None
    for line in log.read_text(errors="replace").splitlines():
        m = ITERATION_LINE.match(line)
        if m:
            last = {"iterations": int(m.group(1)), "objective": float(m.group(2)),
                    "inf_pr": float(m.group(3))}
    return last


def run_in_process(case: Case, env: dict[str, str]) -> dict:
    with tempfile.TemporaryDirectory(prefix="offline_solve_") as tmp:
        workdir = Path(tmp)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(asdict(case)),
               "--workdir", str(workdir)]
        load_before = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, preexec_fn=_limit_memory)
        killed = False
        try:
            code = proc.wait(timeout=case.limit_s)
        except subprocess.TimeoutExpired:
            proc.kill()  # this case's own process, by its handle
            code = proc.wait()
            killed = True
        wall = time.perf_counter() - t0
        path = workdir / "record.json"
        rec = json.loads(path.read_text()) if path.exists() else {"label": case.label,
                                                                   "phase": "start"}
        rec["case"] = asdict(case)
        rec["messages"] = solver_messages(workdir / "log.txt")
        if killed and "live" not in rec:
            it = last_iteration(workdir / "log.txt")
            if it is not None:
                it["elapsed_s"] = wall
                rec["live"] = {"phase": rec["phase"], **it}
    rec["process_wall_s"] = wall
    rec["load_average_1min"] = {"before": load_before, "after": os.getloadavg()[0]}
    if killed:
        rec["outcome"] = f"stopped at the {case.limit_s:g} s limit during {rec['phase']}"
    elif code != 0:
        rec["outcome"] = f"process exited with code {code} during {rec['phase']}"
    elif "error" in rec:
        rec["outcome"] = "build failed"
    else:
        rec["outcome"] = "completed"
    return rec


def summarise(rec: dict) -> None:
    """Medians and distributions of the cold solves (in place)."""
    cold = rec.get("cold") or []
    if not cold:
        rec["cold_summary"] = None
        return
    times = np.array([r["time_s"] for r in cold])
    rec["cold_summary"] = {
        "n": len(cold),
        "time_s": {"min": float(times.min()), "median": float(np.median(times)),
                   "max": float(times.max())},
        "iterations": [r["iterations"] for r in cold],
        "status": cold[0]["status"],
        "success": all(r["success"] for r in cold),
        "objective": cold[0]["objective"],
    }


def compare(records: list[dict]) -> None:
    """Each case against its reference: Ipopt, same problem and transcription, expand
    (else MX); a scheme without an Ipopt case falls back to the problem's other scheme."""
    def ref_for(rec):
        c = rec["case"]
        pool = [r for r in records
                if r["case"]["solver"] == "ipopt" and r["case"]["problem"] == c["problem"]
                and r.get("cold_summary") and r["cold_summary"]["success"]]
        pool.sort(key=lambda r: (r["case"]["scheme"] != c["scheme"], not r["case"]["expand"]))
        return pool[0] if pool else None

    for rec in records:
        ref = ref_for(rec)
        rec["reference"] = ref["label"] if ref else None
        rec["agreement"] = None
        if ref is None or not rec.get("cold_summary"):
            continue
        f, fr = rec["cold_summary"]["objective"], ref["cold_summary"]["objective"]
        q, qr = np.array(rec["solution"]["q"]), np.array(ref["solution"]["q"])
        u, ur = np.array(rec["solution"]["u"]), np.array(ref["solution"]["u"])
        with np.errstate(invalid="ignore", over="ignore"):
            rec["agreement"] = {
                "rel_objective_diff": float((f - fr) / abs(fr)),
                "max_abs_dq_deg": float(np.degrees(np.abs(q - qr).max())),
                "max_abs_du": float(np.abs(u - ur).max()),
                "same_transcription": ref["case"]["scheme"] == rec["case"]["scheme"],
            }
    for rec in records:
        rec.pop("solution", None)


def substep_report() -> dict:
    out = {}
    for name, factory in FACTORIES.items():
        pr = factory()
        t0 = time.perf_counter()
        lam = stiffness(pr)
        m = default_substeps(pr)
        out[name] = {"stiffness_1_s": lam, "default_substeps": m, "dt_s": pr.dt,
                     "measure_s": time.perf_counter() - t0}
    return out


def code_version() -> dict:
    """The commit of the package measured, and whether its sources differ from it."""
    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        res = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)
        return res.stdout.strip() if res.returncode == 0 else ""

    return {"commit": git("rev-parse", "HEAD") or "unknown",
            "modified": bool(git("status", "--porcelain", "--", "emsmpc"))}


def run(quick: bool) -> dict:
    t_start = time.perf_counter()
    code_at_start = code_version()
    env = child_env()
    cases = quick_cases() if quick else full_cases()
    subs = substep_report()
    print("RK4 substeps (default_substeps): " + ", ".join(
        f"{k} {v['default_substeps']} (|lambda|max {v['stiffness_1_s']:.0f} 1/s)"
        for k, v in subs.items()), flush=True)
    records = []
    for i, case in enumerate(cases, 1):
        print(f"[{i}/{len(cases)}] {case.label} (limit {case.limit_s:g} s)", flush=True)
        rec = run_in_process(case, env)
        summarise(rec)
        records.append(rec)
        print(f"[{i}/{len(cases)}] {case.label}: {rec['outcome']} in {rec['process_wall_s']:.1f}"
              f" s (total {time.perf_counter() - t_start:.0f} s)", flush=True)
    compare(records)
    return {
        "benchmark": "offline_solve",
        "problem": "OfflineOptimizer on the reference problems from the reference guess, "
                   "reference subject 75 kg 1.75 m male, seated",
        "quick": quick,
        "machine": machine_info(),
        "code": code_at_start,
        "code_at_end": code_version(),
        "environment": {
            **{v: env.get(v) for v in THREAD_VARS},
            "cpu_count": os.cpu_count(),
            "memory_limit_per_case_GB": MEMORY_LIMIT_BYTES / 1024**3,
        },
        "settings": {
            "guess": "reference (q, qd on the reference, no activation, no stimulation)",
            "warm_start": "primal and dual values of the first cold solve",
            "ipopt": "IpoptOptions defaults (mumps, tol 1e-8) + print_timing_statistics to "
                     "a file (file_print_level 3)",
            "fatrop": "FatropOptions defaults (tol 1e-8)",
            "sqp": "SqpOptions defaults with the named qpsol, an iteration callback",
            "reference_for_agreement": "Ipopt, same problem and transcription, expand",
        },
        "substeps": subs,
        "units": "s unless the key says otherwise; q differences in deg",
        "cases": records,
        "total_runtime_s": time.perf_counter() - t_start,
    }


# ---------------------------------------------------------------------------------------
# Markdown


def _g(v, fmt: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def _commit(code: dict) -> str:
    return code["commit"][:10] + (" (sources modified)" if code["modified"] else "")


def _rmse(rec: dict) -> str:
    r = rec.get("rmse_deg")
    return "-" if not r else " / ".join(f"{v:.3g}" for v in r.values())


def _status(row: dict | None) -> str:
    if not row:
        return "-"
    return f"{row['status']}" + ("" if row["success"] else " (FAILED)")


def write_markdown(res: dict, path: Path) -> None:
    env = res["environment"]
    lines = [
        "# Offline OCP: build and solve cost per transcription and solver",
        "",
        f"{res['machine']['platform']}, {env['cpu_count']} cores, casadi "
        f"{res['machine']['casadi']}; "
        + ", ".join(f"{v}={env[v] or 'unset'}" for v in THREAD_VARS)
        + f"; emsmpc {_commit(res['code'])}"
        + (f" at the start, {_commit(res['code_at_end'])} at the end"
           if res["code_at_end"] != res["code"] else "")
        + (" (quick mode: K1 over 0.2 s, one repetition)" if res["quick"] else ""),
        "",
        "Cold = from the reference guess (min / median / max over the repetitions, n in "
        "brackets), warm = re-solve from the first cold solve's primal and dual values. "
        "`ref` = Ipopt on the same problem and transcription with expand; rel. diff = "
        "(f - f_ref) / |f_ref|; dq = max |q - q_ref solution| (deg). RMSE: tracking error "
        "per joint, deg (K1: knee; L5: hip rotation / abduction / flexion, knee, ankle). "
        "Build times in s.",
        "",
        "| case | N | n_w | model | transcr. | solver build | cold s | cold it | warm s "
        "| warm it | status | objective | rel. diff | dq deg | RMSE deg |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["cases"]:
        b, s, cs, w = r.get("build_s", {}), r.get("size", {}), r.get("cold_summary"), r.get("warm")
        ag = r.get("agreement") or {}
        if cs:
            t = cs["time_s"]
            cold = f"{t['min']:.2f} / {t['median']:.2f} / {t['max']:.2f} ({cs['n']})"
            its = "/".join(str(i) for i in sorted(set(cs["iterations"])))
            status = _status({"status": cs["status"], "success": cs["success"]})
        else:
            cold, its = "-", "-"
            status = r["outcome"] if r["outcome"] != "completed" else "-"
        diff = _g(ag.get("rel_objective_diff"), ".1e")
        if ag and not ag["same_transcription"]:
            diff += " (vs collocation)"
        lines.append(
            f"| {r['label']} | {s.get('N', '-')} | {s.get('n_w', '-')} "
            f"| {_g(b.get('model'), '.2f')} | {_g(b.get('transcription'), '.2f')} "
            f"| {_g(b.get('solver'), '.2f')} | {cold} | {its} "
            f"| {_g(w['time_s'] if w else None, '.2f')} | {w['iterations'] if w else '-'} "
            f"| {status} | {_g(cs['objective'] if cs else None, '.7g')} | {diff} "
            f"| {_g(ag.get('max_abs_dq_deg'), '.1e')} | {_rmse(r)} |"
        )
    lines += [
        "",
        "Where the first cold solve's time goes: `functions` = wall time in CasADi's NLP "
        "functions (sum of the t_wall_nlp_* stats), `solver` = the rest (linear algebra, "
        "QPs, bookkeeping); process CPU time user / system; `load` = the machine's 1-min "
        "load average when the case started (other processes share the 2 cores).",
        "",
        "| case | solve s | functions s | solver s | per iteration s | cpu user s | cpu sys s "
        "| load |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["cases"]:
        if not r.get("cold"):
            continue
        c = r["cold"][0]
        per_it = c["time_s"] / c["iterations"] if c["iterations"] > 0 else None
        lines.append(
            f"| {r['label']} | {c['time_s']:.2f} | {c['nlp_functions_s']:.2f} "
            f"| {c['time_s'] - c['nlp_functions_s']:.2f} | {_g(per_it, '.3f')} "
            f"| {c['cpu_user_s']:.2f} | {c['cpu_sys_s']:.2f} "
            f"| {r['load_average_1min']['before']:.1f} |"
        )
    ipopt = [r for r in res["cases"] if r.get("cold") and "ipopt_timing" in r["cold"][0]]
    if ipopt:
        lines += [
            "",
            "Ipopt's timing statistics (first cold solve, wall s). With MUMPS Ipopt does not "
            "time the numeric factorisation on its own (LinearSystemFactorization stays 0): "
            "`factorisation` = the augmented-system solves (StdAugSystemSolverMultiSolve) "
            "minus the back-solves, symbolic factorisation and scaling. `regularised` = "
            "iterations with a Hessian shift (each costs extra factorisations until the "
            "inertia is right) and the largest shift.",
            "",
            "| case | iterations | overall | aug. system solves | factorisation "
            "| per iteration | back-solve | symbolic | function evaluations | regularised "
            "| cpu sys |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in ipopt:
            c = r["cold"][0]
            tm = c["ipopt_timing"]

            def wall(key, tm=tm):
                return tm.get(key, {}).get("wall")

            multi = wall("StdAugSystemSolverMultiSolve")
            parts = [wall(k) or 0.0 for k in ("LinearSystemBackSolve",
                                              "LinearSystemSymbolicFactorization",
                                              "LinearSystemScaling")]
            fac = multi - sum(parts) if multi is not None else None
            fac_it = fac / c["iterations"] if fac is not None and c["iterations"] > 0 else None
            reg = (f"{c['regularized_iterations']} (max {c['max_regularization']:.2g})"
                   if "regularized_iterations" in c else "-")
            lines.append(
                f"| {r['label']} | {c['iterations']} | {_g(wall('OverallAlgorithm'), '.2f')} "
                f"| {_g(multi, '.2f')} | {_g(fac, '.2f')} | {_g(fac_it, '.3f')} "
                f"| {_g(parts[0], '.2f')} | {_g(parts[1], '.2f')} "
                f"| {_g(wall('Function Evaluations'), '.2f')} | {reg} "
                f"| {_g(tm.get('OverallAlgorithm', {}).get('sys'), '.2f')} |"
            )
    lines += ["", "RK4 substeps asked for by `default_substeps` (|lambda|max dt / M <= 2.5):", ""]
    for name, v in res["substeps"].items():
        lines.append(f"- {name}: M = {v['default_substeps']} (largest |eigenvalue| "
                     f"{v['stiffness_1_s']:.0f} 1/s, dt {v['dt_s']:g} s)")
    notes = []
    for r in res["cases"]:
        bits = []
        if r["outcome"] != "completed":
            bits.append(r["outcome"])
        if r.get("error"):
            bits.append(f"error: `{r['error'].splitlines()[0][:300]}`")
        if r.get("live") and r["outcome"].startswith("stopped"):
            lv = r["live"]
            solving = r["process_wall_s"] - r.get("phase_started_s", 0.0)
            if lv["iterations"] == 0:
                bits.append(f"no iteration completed in {solving:.0f} s of solving (the first "
                            "QP had not returned)")
            else:
                at = lv["elapsed_s"] - r.get("phase_started_s", 0.0)
                bits.append(f"{lv['iterations']} iterations completed in the first {at:.0f} s "
                            f"of {solving:.0f} s of solving (objective then "
                            f"{lv['objective']:.4g})")
        if r.get("repetitions_dropped"):
            bits.append(r["repetitions_dropped"])
        cs = r.get("cold_summary")
        if cs and not cs["success"]:
            bits.append(f"did not converge: {cs['status']}")
        if r.get("messages"):
            bits.append("messages: " + "; ".join(f"`{m[:200]}`" for m in r["messages"][:3]))
        if r["case"].get("note"):
            bits.append(r["case"]["note"])
        if bits:
            notes.append(f"- {r['label']}: " + "; ".join(bits))
    if notes:
        lines += ["", "Failures, limits and notes:", "", *notes]
    lines += ["", f"Total runtime {res['total_runtime_s']:.0f} s.", ""]
    path.write_text("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="K1 over 0.2 s, ipopt and fatrop, one repetition (CI smoke run)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--workdir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child_main(args.child, args.workdir)
        return
    res = run(args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    name = "offline_solve_quick" if args.quick else "offline_solve"
    (args.out / f"{name}.json").write_text(json.dumps(res, indent=2))
    write_markdown(res, args.out / f"{name}.md")
    print(f"wrote {args.out / (name + '.json')} and .md")


if __name__ == "__main__":
    main()
