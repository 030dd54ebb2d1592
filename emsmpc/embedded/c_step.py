"""The RTI step as C: generated, compiled, loaded or timed without Python.

:func:`write_sources` writes one problem's C step into a folder:

* the CasADi-generated functions of
  :class:`~emsmpc.embedded.step_functions.StepFunctions` (``emsmpc_step_gen.c/.h``);
* the problem's sizes (``emsmpc_dims.h``) and constants (``emsmpc_data.h``: index maps,
  bounds, the cost's Hessian blocks, limits);
* the step itself (``emsmpc_rti.c/.h``: the API, the collocation elimination, HPIPM's
  condensing, the least-distance form, DAQP, the two phases);
* a timing harness (``emsmpc_harness.c``).

:func:`build` compiles them with the machine's C compiler into a shared library and the
harness. It links HPIPM, BLASFEO, DAQP and LAPACK: by default the builds tuned for the
processor where they are installed (acados's HPIPM and BLASFEO, scipy-openblas32's
OpenBLAS), else the casadi wheel's, which are always there
(:mod:`emsmpc.embedded.libraries`). There is no Python in the step.
:class:`CStep` calls the library from Python (ctypes), to test it against the Python
controller.

Cross-compiling for another target: copy the folder, point ``-I``/``-L`` at those
libraries built for the target, and compile the same C files (``docs/embedded.md``).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from emsmpc.codegen import c_compiler, cache_dir
from emsmpc.embedded.libraries import Libraries, libraries
from emsmpc.embedded.loader import load
from emsmpc.embedded.step_functions import StepDims, StepFunctions
from emsmpc.errors import ConfigError

log = logging.getLogger("emsmpc")

#: Compiler flags (-O2, as the rest of emsmpc's generated C).
FLAGS: tuple[str, ...] = ("-O2",)

#: The hand-written C of the step, shipped with the package.
RUNTIME_FILES = ("emsmpc_rti.c", "emsmpc_rti.h", "emsmpc_harness.c")

#: The built library and harness, in the build folder.
LIBRARY, HARNESS = "libemsmpc_rti.so", "emsmpc_harness"

#: Every file a build writes into its folder (a folder holding others is not replaced).
_OUTPUTS = {"emsmpc_step_gen.c", "emsmpc_step_gen.h", "emsmpc_dims.h", "emsmpc_data.h",
            "emsmpc_rti.c", "emsmpc_rti.h", "emsmpc_harness.c", "emsmpc_step_gen.o",
            "emsmpc_rti.o", LIBRARY, HARNESS, "key", "w_init.txt", "README.txt"}

#: Status codes of emsmpc_rti_feedback (emsmpc_rti.h).
STATUS = {0: "ok", 1: "fallback: QP failed", 2: "fallback: not prepared", 3: "error",
          4: "fallback: non-finite estimate",
          5: "fallback: new parameters without sensitivities"}


def _c_array(ctype: str, name: str, values: np.ndarray) -> str:
    """A static const C array (at least one element: C has no empty arrays)."""
    v = np.asarray(values).ravel(order="F")
    if v.size == 0:
        v = np.zeros(1, dtype=v.dtype)
    if ctype == "int":
        body = ", ".join(str(int(x)) for x in v)
    else:  # infinite bounds as DAQP's infinity
        body = ", ".join(repr(float(np.clip(x, -1e30, 1e30))) for x in v)
    return f"static const {ctype} {name}[{v.size}] = {{{body}}};"


#: The feedback's QP solver: DAQP on the fully condensed QP (its active set prepared and
#: warm), or HPIPM's Riccati interior point on the QP partially condensed onto blocks.
QP_CHOICES = ("auto", "daqp", "hpipm")


def default_blocks(N: int) -> int:
    """HPIPM's partial condensing blocks for N stages: N/3 (L5, N = 25, tolerance 1e-8:
    8 blocks took 1.44 ms per IPM solve, 25 (none) 1.82 ms, 5 1.59 ms, 1 (full) 6.7 ms;
    at the default tolerance, 1e-6, the feedback was flat from 6 to 13 blocks, 0.94-0.96
    ms, and 1.06 ms with 4)."""
    return max(1, round(N / 3))


#: From this many condensed QP variables (N nu) on, "auto" takes HPIPM's IPM with a
#: tuned BLASFEO. Measured (benchmarks/c_step.py, acados's BLASFEO): K1 (50 variables)
#: feedback DAQP 0.016 ms, IPM 0.070 ms; L5 (250) DAQP 1.92 ms, IPM 0.86 ms, and the
#: IPM's preparation 1.07 ms against DAQP's 5.8 ms.
IPM_FROM_VARIABLES = 100


def qp_choice(qp: str, libs: Libraries, dims: StepDims) -> str:
    """The QP solver for ``qp``. "auto": HPIPM's IPM with a BLASFEO built for the
    processor on a QP of at least :data:`IPM_FROM_VARIABLES` condensed variables, else
    DAQP (with the casadi wheel's generic BLASFEO the IPM's Riccati recursion was 4x
    slower: L5's feedback 3.3 ms against DAQP's 1.9 ms)."""
    if qp not in QP_CHOICES:
        raise ConfigError(f"qp must be one of {', '.join(QP_CHOICES)}, got {qp!r}")
    if qp == "auto":
        tuned = libs.hpipm != "casadi"
        return "hpipm" if tuned and dims.n >= IPM_FROM_VARIABLES else "daqp"
    return qp


def _dims_header(fns: StepFunctions, qp: str, blocks: int) -> str:
    d: StepDims = fns.dims
    macros = {"N": (d.N, "stages"), "NX": (d.nx, "states"),
              "NU": (d.nu, "muscle groups (controls)"), "NQ": (d.nq, "joint angles"),
              "NP": (d.np_, "model parameters (disturbance estimate)"),
              "NPS": (d.nps, "parameter sensitivities: NP, or 0 (the feedback's p_hat must "
                      "then be the preparation's p)"),
              "NZ": (d.nz, "collocation states per interval"),
              "NBX": (fns.x_bounded.size, "bounded states per stage"),
              "NDU": (d.n, "dense QP variables: N nu"), "NA": (d.m, "bounded-state rows"),
              "NW": (d.n_w, "decision variables"),
              "QP_HPIPM": (int(qp == "hpipm"), "1: HPIPM's IPM solves the feedback's QP, "
                           "0: DAQP"),
              "N2": (blocks, "HPIPM's partial condensing blocks (with QP_HPIPM)")}
    lines = ["/* Generated by emsmpc for one problem: its sizes. */", "#ifndef EMSMPC_DIMS_H",
             "#define EMSMPC_DIMS_H"]
    lines += [f"#define EMSMPC_{k} {v} /* {why} */" for k, (v, why) in macros.items()]
    lines += [f"#define EMSMPC_RAMP_RATE {fns.ramp_rate!r} /* a fallback ramp's decrease "
              "per sample */", "#endif", ""]
    return "\n".join(lines)


def _data_header(fns: StepFunctions) -> str:
    """The problem's index maps, bounds, cost blocks and limits (emsmpc_rti.c's only)."""
    tr, cb = fns.tr, fns.cost_blocks
    z = tr.xc_idx if tr.xc_idx is not None else np.zeros((0, tr.N), int)
    arrays = [
        ("int", "emsmpc_x_idx", tr.x_idx),  # column-major: stage k's nx entries in a row
        ("int", "emsmpc_v_idx", tr.v_idx), ("int", "emsmpc_u_idx", tr.u_idx),
        ("int", "emsmpc_z_idx", z), ("int", "emsmpc_x_bounded", fns.x_bounded),
        ("double", "emsmpc_lbw", fns.lbw), ("double", "emsmpc_ubw", fns.ubw),
        ("double", "emsmpc_x_min", tr.problem.x_min), ("double", "emsmpc_x_max",
                                                       tr.problem.x_max),
        # the cost's Hessian blocks, each column-major, stage after stage
        ("double", "emsmpc_Q", np.stack([q.ravel(order="F") for q in cb["Q"]]).T),
        ("double", "emsmpc_S", np.stack([m.ravel(order="F") for m in cb["S"]]).T),
        ("double", "emsmpc_R", np.stack([m.ravel(order="F") for m in cb["R"]]).T),
        ("double", "emsmpc_u_cap", fns.u_cap)]
    lines = ["/* Generated by emsmpc for one problem: index maps into w (stage-major), the",
             " * QP's bounds (+-1e30: none), the cost's Hessian blocks, the intensity",
             " * ceiling per group. */", "#ifndef EMSMPC_DATA_H", "#define EMSMPC_DATA_H"]
    lines += [_c_array(t, name, v) for t, name, v in arrays]
    lines += ["#endif", ""]
    return "\n".join(lines)


def check_folder(folder: Path) -> None:
    """Raise FileExistsError when ``folder`` holds files other than a C step's (a C step
    is only written into a new or empty folder, or over an earlier C step)."""
    folder = Path(folder)
    if folder.exists() and any(p.name not in _OUTPUTS for p in folder.iterdir()):
        raise FileExistsError(f"{folder} exists and holds other files: choose an empty or "
                              "new folder for the C step")


def write_sources(fns: StepFunctions, folder: Path, qp: str = "daqp",
                  blocks: int | None = None) -> list[Path]:
    """Write the C step of ``fns`` into ``folder`` (created; a C step written there before
    is replaced); returns the files. ``qp``: "daqp" or "hpipm" (the feedback's solver),
    ``blocks``: HPIPM's partial condensing blocks (default :func:`default_blocks`).

    Raises:
        FileExistsError: ``folder`` holds files other than a C step's.
        ConfigError: an unknown ``qp``, or ``blocks`` outside [1, N].
    """
    if qp not in ("daqp", "hpipm"):
        raise ConfigError(f"qp must be daqp or hpipm, got {qp!r}")
    blocks = default_blocks(fns.dims.N) if blocks is None else int(blocks)
    if not 1 <= blocks <= fns.dims.N:
        raise ConfigError(f"blocks must be in [1, {fns.dims.N}] (the stages), got {blocks}")
    folder = Path(folder)
    check_folder(folder)
    folder.mkdir(parents=True, exist_ok=True)
    gen = ca.CodeGenerator("emsmpc_step_gen.c", {"with_header": True})
    for f in (fns.stage_data, fns.output, fns.drive):
        gen.add(f)
    gen.generate(str(folder) + os.sep)
    (folder / "emsmpc_dims.h").write_text(_dims_header(fns, qp, blocks))
    (folder / "emsmpc_data.h").write_text(_data_header(fns))
    pkg = resources.files("emsmpc.embedded") / "c"
    for name in RUNTIME_FILES:
        (folder / name).write_text((pkg / name).read_text())
    return sorted(folder.iterdir())


@dataclass(frozen=True)
class BuiltStep:
    """A compiled C step: its folder, shared library and harness, the compile time (s; 0
    when found in the cache) and the libraries it links."""

    folder: Path
    library: Path
    harness: Path
    compile_time_s: float
    libraries: Libraries
    qp: str


def build(fns: StepFunctions, folder: Path | None = None,
          flags: tuple[str, ...] = FLAGS, libs: Libraries | None = None,
          qp: str = "auto", blocks: int | None = None) -> BuiltStep:
    """Write and compile the C step.

    Without ``folder`` the build is cached (``cache_dir()/c_step_<hash of the sources,
    flags and libraries>``): built once per machine, found again by the next process.
    With ``folder`` the sources are written and compiled there, replacing a C step built
    there before. ``libs``: the libraries to link (default :func:`libraries`'s choice,
    the tuned builds where installed). ``qp``: the feedback's QP solver ("auto", "daqp",
    "hpipm"; auto: HPIPM with a tuned BLASFEO, else DAQP), ``blocks``: HPIPM's partial
    condensing blocks.

    Raises:
        RuntimeError: no C compiler, or the compile failed (its first error line).
        FileExistsError: ``folder`` exists and holds files other than a C step's.
    """
    cc = c_compiler()
    if cc is None:
        raise RuntimeError("no C compiler (set CC, or install gcc): the C step needs one")
    libs = libraries() if libs is None else libs
    qp = qp_choice(qp, libs, fns.dims)
    t0 = time.perf_counter()
    if folder is not None:
        target = Path(folder)
        write_sources(fns, target, qp, blocks)
        key = _key(target, flags, libs)
        _compile(cc, target, flags, libs)
        (target / "key").write_text(key)
        return BuiltStep(target, target / LIBRARY, target / HARNESS, time.perf_counter() - t0,
                         libs, qp)
    with tempfile.TemporaryDirectory(dir=cache_dir()) as tmp:
        write_sources(fns, Path(tmp), qp, blocks)
        key = _key(Path(tmp), flags, libs)
        target = Path(cache_dir()) / f"c_step_{key}"
        if _complete(target, key):
            return BuiltStep(target, target / LIBRARY, target / HARNESS, 0.0, libs, qp)
        staging = target.parent / f".{target.name}.{os.getpid()}.part"
        shutil.rmtree(staging, ignore_errors=True)
        shutil.copytree(tmp, staging)
    # Compiled in the staging folder, then renamed into place: parallel processes (the
    # test workers) may build the same step at once, and none may load a half-built one.
    _compile(cc, staging, flags, libs)
    (staging / "key").write_text(key)
    if target.exists() and not _complete(target, key):
        shutil.rmtree(target, ignore_errors=True)  # a stale or broken cached build
    try:
        os.rename(staging, target)
    except OSError:  # another process finished first: use its build
        shutil.rmtree(staging, ignore_errors=True)
        if not _complete(target, key):
            raise
    return BuiltStep(target, target / LIBRARY, target / HARNESS, time.perf_counter() - t0,
                     libs, qp)


def _key(folder: Path, flags: tuple[str, ...], libs: Libraries) -> str:
    """A hash of the sources in ``folder``, the compile and link commands (flags,
    libraries), the libraries' versions and CasADi's version."""
    text = "".join(p.read_text() for p in sorted(folder.iterdir())
                   if p.is_file() and p.suffix in (".c", ".h"))
    text += libs.label + " ".join(" ".join(c) for c in compile_commands("cc", Path("."),
                                                                        flags, libs))
    return hashlib.sha256((text + ca.__version__).encode()).hexdigest()[:16]


def _complete(folder: Path, key: str) -> bool:
    """Whether ``folder`` holds a finished build of the sources hashed to ``key``."""
    stamp = folder / "key"
    return (stamp.is_file() and stamp.read_text() == key and (folder / LIBRARY).is_file()
            and (folder / HARNESS).is_file())


def route_defines(libs: Libraries) -> tuple[str, ...]:
    """The step's defines that follow from the libraries: the collocation elimination's
    LU by BLASFEO where BLASFEO is built for the processor (acados's: twice as fast as
    scipy-openblas32's LAPACK on L5's blocks), by LAPACK with the casadi wheel's generic
    BLASFEO (which took twice LAPACK's time)."""
    return ("-DEMSMPC_ELIMINATE_BLASFEO",) if libs.hpipm != "casadi" else ()


def compile_commands(cc: str, folder: Path, flags: tuple[str, ...] = FLAGS,
                     libs: Libraries | None = None) -> list[list[str]]:
    """The compiler calls that build the library and the harness from the sources in
    ``folder`` against ``libs`` (default :func:`libraries`'s choice; what :func:`build`
    runs)."""
    libs = libraries() if libs is None else libs
    common = [*flags, "-DEMSMPC_TIMING", *libs.defines, *route_defines(libs), "-I",
              str(folder)]
    for inc in libs.include:
        common += ["-I", inc]
    link = list(libs.link)
    objects = [str(folder / f"{name}.o") for name in ("emsmpc_step_gen", "emsmpc_rti")]
    compiles = [[cc, *common, "-fPIC", "-c", str(folder / f"{Path(o).stem}.c"), "-o", o]
                for o in objects]
    # -Bsymbolic: the library's calls of its own functions (the generated stage data and
    # output map) bind to its own, also where another step's library loaded first into
    # the same namespace exports the same names (emsmpc.embedded.loader).
    return [*compiles, [cc, "-shared", "-Wl,-Bsymbolic", *objects, "-o",
                        str(folder / LIBRARY), *link],
            [cc, *common, *objects, str(folder / "emsmpc_harness.c"), "-o",
             str(folder / HARNESS), *link]]


def _compile(cc: str, folder: Path, flags: tuple[str, ...], libs: Libraries) -> None:
    """The library and the harness from the sources in ``folder``."""
    log.info("compiling the C step in %s against %s (once per machine; seconds) ...",
             folder, libs.label)
    for cmd in compile_commands(cc, folder, flags, libs):
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode != 0:
            first = (run.stderr.strip().splitlines() or ["(no output)"])[0]
            raise RuntimeError(f"compiling the C step failed: {first}")


_D = ctypes.POINTER(ctypes.c_double)


def _ptr(a: np.ndarray) -> ctypes._Pointer:
    return a.ctypes.data_as(_D)


class _Buffer:
    """A fixed input or output array of the C API and its pointer, made once (ctypes
    conversions per call cost more than the K1 feedback itself)."""

    def __init__(self, name: str, shape: tuple[int, ...]) -> None:
        self.name, self.shape = name, shape
        self.array = np.zeros(shape)
        self.ptr = _ptr(self.array)

    def set(self, value: np.ndarray) -> ctypes._Pointer:
        value = np.asarray(value, float)
        if value.shape != self.shape:
            raise ValueError(f"{self.name} must have shape {self.shape}, got {value.shape}")
        self.array[...] = value
        return self.ptr


class CStep:
    """The compiled C step called from Python: one ``emsmpc_rti`` state.

    Args:
        built: :func:`build`'s result.
        dims: the step's sizes.
        w_init: (n_w,) the first linearisation point (a converged plan).
        u_last: (nu,) the last stimulation sent (default none).
    """

    _s: int | None = None  # the C state; None before create and after close

    def __init__(self, built: BuiltStep, dims: StepDims, w_init: np.ndarray,
                 u_last: np.ndarray | None = None) -> None:
        # In a namespace of its own when its HPIPM is not the one casadi uses (loader).
        lib = load(built.library, built.libraries.hpipm_dir)
        self._lib, self.dims = lib, dims
        d = dims
        window = (d.N + 1, d.nq)
        self._in = {name: _Buffer(name, shape) for name, shape in (
            ("w", (d.n_w,)), ("u_last", (d.nu,)), ("r_prev", (d.nu,)), ("q_ref", window),
            ("qd_ref", window), ("p", (d.np_,)), ("x_hat", (d.nx,)), ("p_hat", (d.np_,)))}
        w0 = self._in["w"].set(w_init)
        u0 = self._in["u_last"].set(np.zeros(d.nu) if u_last is None else u_last)
        self._u = _Buffer("u", (d.nu,))
        self._s = lib.emsmpc_rti_create(w0, u0)
        if not self._s:
            raise RuntimeError("emsmpc_rti_create failed: out of memory, or HPIPM's "
                               "condensed QP does not have the generated sizes")
        # Views of the state's own arrays (fixed for its life).
        self._w_view = np.ctypeslib.as_array(lib.emsmpc_rti_w(self._s), (d.n_w,))
        self._sol_view = np.ctypeslib.as_array(lib.emsmpc_rti_solution(self._s), (d.n_w,))

    def close(self) -> None:
        if self._s:
            self._lib.emsmpc_rti_free(self._s)
            self._s = None

    def __del__(self) -> None:
        self.close()

    def prepare(self, q_ref: np.ndarray, qd_ref: np.ndarray, p: np.ndarray) -> int:
        """The preparation phase for the reference window (N+1, nq) rad and rad/s and the
        disturbance estimate p (np,); returns the status code."""
        b = self._in
        return int(self._lib.emsmpc_rti_prepare(self._s, b["q_ref"].set(q_ref),
                                                b["qd_ref"].set(qd_ref), b["p"].set(p)))

    def prepare_at(self, w: np.ndarray, r_prev: np.ndarray, q_ref: np.ndarray,
                   qd_ref: np.ndarray, p: np.ndarray) -> int:
        """The preparation at the linearisation point w (n_w,) as it is (no shift, no
        clip), with the previous control's recruitment r_prev (nu,); the rest as
        :meth:`prepare`. For a caller that keeps the trajectory (the Python controller
        with this step as its QP: :mod:`emsmpc.embedded.qp_backend`)."""
        b = self._in
        return int(self._lib.emsmpc_rti_prepare_at(
            self._s, b["w"].set(w), b["r_prev"].set(r_prev), b["q_ref"].set(q_ref),
            b["qd_ref"].set(qd_ref), b["p"].set(p)))

    def feedback(self, x_hat: np.ndarray, p_hat: np.ndarray) -> tuple[np.ndarray, int]:
        """(u (nu,), status): the stimulation for the state estimate x_hat (nx,) and the
        disturbance estimate p_hat (np,)."""
        b = self._in
        status = int(self._lib.emsmpc_rti_feedback(self._s, b["x_hat"].set(x_hat),
                                                   b["p_hat"].set(p_hat), self._u.ptr))
        return self._u.array.copy(), status

    @property
    def w(self) -> np.ndarray:
        """(n_w,) the current linearisation point (a copy)."""
        return self._w_view.copy()

    @property
    def solution(self) -> np.ndarray:
        """(n_w,) a copy of the decision vector the next preparation shifts."""
        return self._sol_view.copy()

    def step_from(self, w: np.ndarray) -> np.ndarray:
        """(n_w,) the solution minus w: the QP's step from the linearisation point w."""
        return self._sol_view - w

    @property
    def iterations(self) -> int:
        return int(self._lib.emsmpc_rti_iterations(self._s))

    @property
    def exitflag(self) -> int:
        return int(self._lib.emsmpc_rti_exitflag(self._s))


__all__ = ["FLAGS", "QP_CHOICES", "STATUS", "BuiltStep", "CStep", "build", "check_folder",
           "compile_commands", "default_blocks", "qp_choice", "write_sources"]
