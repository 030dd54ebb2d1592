"""CasADi Functions compiled to C once and cached on disk, with a clean fallback.

:func:`compiled` generates C for a Function with CasADi's code generator, compiles it
with the machine's C compiler into a shared library named by a hash of the source and
the flags, and loads it with :func:`casadi.external`. The next process with the same
Function finds the library in the cache and skips the compiler. Without a compiler, if
compiling fails, or with ``EMSMPC_NO_COMPILE=1``, the Function itself is returned (it
runs in CasADi's virtual machine, slower, same results) and the status says why.

Cache directory: ``$EMSMPC_CACHE_DIR``, else ``~/.cache/emsmpc``, else a temporary
directory when the home is not writable.

A compile takes seconds (L5's stage Jacobian ~8 s with gcc -O2); before it starts, and
when a Function falls back to the VM, a message goes to the ``emsmpc`` logger (INFO and
WARNING): the command line prints them, a library user sees them with
``logging.basicConfig(level=logging.INFO)``.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

#: Flags for the generated C. Measured on L5's mapped stage Jacobian (25 stages):
#: -O1 0.72 ms per evaluation (7 s of gcc), -O2 0.58 ms (17 s), -O3 -march=native
#: 0.45 ms (16 s, but not portable across machines sharing a cache).
DEFAULT_FLAGS: tuple[str, ...] = ("-O2",)
#: Longest a compile may take before the Function runs in the VM instead, s.
COMPILE_TIMEOUT_S = 600.0

log = logging.getLogger("emsmpc")


@dataclass(frozen=True)
class CompiledFunction:
    """What :func:`compiled` gives: the Function to call and how it runs.

    Attributes:
        function: the compiled (or, on fallback, the original) Function.
        status: "compiled" (built now), "cached" (library found), or the reason for
            running in the VM ("EMSMPC_NO_COMPILE set", "no C compiler", "no cache
            directory: ...", "compile failed: ...").
        compile_time_s: s spent in the compiler in this call (0 when cached or VM).
        library: path of the shared library, or None in the VM.
    """

    function: ca.Function
    status: str
    compile_time_s: float = 0.0
    library: Path | None = None

    @property
    def is_compiled(self) -> bool:
        return self.library is not None


def function_name(*parts: str) -> str:
    """A valid CasADi Function name (a C identifier: letters, digits, single
    underscores) from free-text parts such as a problem's name."""
    text = "_".join(re.sub(r"[^A-Za-z0-9]+", "_", p).strip("_") for p in parts)
    text = re.sub(r"_+", "_", text).strip("_")
    return text if text[:1].isalpha() else f"f_{text}"


def c_compiler() -> str | None:
    """Path of a C compiler (``$CC``, gcc, cc or clang), or None."""
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")


def cache_dir() -> Path:
    """The directory the libraries are cached in (created if missing)."""
    env = os.environ.get("EMSMPC_CACHE_DIR")
    candidates = [Path(env)] if env else []
    candidates += [Path.home() / ".cache" / "emsmpc",
                   Path(tempfile.gettempdir()) / f"emsmpc-cache-{os.getuid()}"]
    for d in candidates:
        try:
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK):
                return d
        except OSError:
            continue
    raise OSError(f"no writable cache directory among {[str(c) for c in candidates]}")


def compiled(f: ca.Function, flags: tuple[str, ...] = DEFAULT_FLAGS) -> CompiledFunction:
    """``f`` as compiled C (see the module docstring); never raises for want of a compiler."""
    out = _compiled(f, flags)
    if not out.is_compiled:
        log.warning("%s runs in CasADi's virtual machine (%s): slower than generated C, "
                    "same results", f.name(), out.status)
    return out


def _compiled(f: ca.Function, flags: tuple[str, ...]) -> CompiledFunction:
    if os.environ.get("EMSMPC_NO_COMPILE", "") not in ("", "0"):
        return CompiledFunction(f, "EMSMPC_NO_COMPILE set")
    cc = c_compiler()
    if cc is None:
        return CompiledFunction(f, "no C compiler")
    try:
        folder = cache_dir()
    except OSError as exc:
        return CompiledFunction(f, f"no cache directory: {exc}")
    with tempfile.TemporaryDirectory() as tmp:
        name = f"{f.name()}.c"
        gen = ca.CodeGenerator(name, {"with_header": False})
        gen.add(f)
        gen.generate(tmp + os.sep)
        source = Path(tmp, name).read_text()
    key = hashlib.sha256((source + " ".join(flags) + ca.__version__).encode()).hexdigest()[:20]
    lib = folder / f"{f.name()}_{key}.so"
    if lib.exists():
        try:
            return CompiledFunction(ca.external(f.name(), str(lib)), "cached", 0.0, lib)
        except RuntimeError:
            lib.unlink(missing_ok=True)  # a broken library: build it again
    src = folder / f"{f.name()}_{key}.c"
    src.write_text(source)
    log.info("compiling %s to C with %s (once per machine, cached in %s; seconds) ...",
             f.name(), Path(cc).name, folder)
    part = lib.with_suffix(f".{os.getpid()}.part")  # atomic: parallel processes race here
    t0 = time.perf_counter()
    try:
        subprocess.run([cc, *flags, "-fPIC", "-shared", str(src), "-o", str(part), "-lm"],
                       check=True, capture_output=True, timeout=COMPILE_TIMEOUT_S)
        part.replace(lib)
        out = ca.external(f.name(), str(lib))
    except (subprocess.SubprocessError, OSError, RuntimeError) as exc:
        part.unlink(missing_ok=True)
        why = getattr(exc, "stderr", b"") or str(exc).encode()
        first = why.decode(errors="replace").strip().splitlines()[:1]
        return CompiledFunction(f, f"compile failed: {first[0] if first else type(exc).__name__}")
    finally:
        src.unlink(missing_ok=True)
    elapsed = time.perf_counter() - t0
    log.info("compiled %s in %.1f s", f.name(), elapsed)
    return CompiledFunction(out, "compiled", elapsed, lib)


class BufferedFunction:
    """A Function with dense inputs and outputs called through fixed numpy buffers.

    CasADi converts every numpy argument to a DM and every result back (~30 us per
    argument measured on the IMU inverse kinematics' six-argument step, five times its
    compiled evaluation); binding numpy arrays once with ``Function.buffer()`` skips
    that. ``f(*args)`` copies the arguments in and returns the outputs as (nnz,) views
    of this object's buffers: the next call overwrites them.
    """

    def __init__(self, f: ca.Function) -> None:
        for i in range(f.n_in()):
            if not f.sparsity_in(i).is_dense():
                raise ValueError(f"{f.name()}: input {f.name_in(i)} is not dense")
        self.function = f
        self.inputs = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self.outputs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        self._fb, self._eval = f.buffer()
        for i, b in enumerate(self.inputs):
            self._fb.set_arg(i, memoryview(b))
        for i, b in enumerate(self.outputs):
            self._fb.set_res(i, memoryview(b))

    def __call__(self, *args: np.ndarray | float) -> list[np.ndarray]:
        for buf, a in zip(self.inputs, args, strict=True):
            buf[:] = np.ravel(a, order="F") if np.ndim(a) > 1 else a
        self._eval()
        if self._fb.ret() != 0:
            raise RuntimeError(f"{self.function.name()} returned {self._fb.ret()}")
        return self.outputs

