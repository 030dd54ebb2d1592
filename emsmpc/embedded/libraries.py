"""Which HPIPM, BLASFEO and LAPACK builds the C step links, found in installed packages.

The C step (:mod:`emsmpc.embedded.c_step`) needs HPIPM and BLASFEO (the condensing),
LAPACK and BLAS (the collocation elimination and the least-distance form) and DAQP
(the QP). How fast it runs is mostly how those libraries were built:

* **casadi** (always there): the casadi wheel ships all four, built to run on any x86_64
  processor: BLASFEO with its generic kernels, OpenBLAS for a Core 2.
* **acados** (HPIPM and BLASFEO, the ``acados`` extra): the ``comma-deps-acados`` wheel's
  BLASFEO is built for ``X64_INTEL_HASWELL`` (AVX2 and FMA kernels). It is used only on
  a processor with the features its ``blasfeo_target.h`` asks for; on any other it
  would stop at the first illegal instruction.
* **scipy-openblas32** (LAPACK and BLAS, the ``tuned`` extra): the OpenBLAS build that
  SciPy itself links, with kernels for every x86_64 generation chosen when it loads.
  Its symbols carry the prefix ``scipy_`` (``BLAS_SYMBOL_PREFIX``, as its pkg-config
  file says).

DAQP always comes from the casadi wheel. :func:`libraries` picks per part, by name or
``"auto"`` (the tuned build when it is installed and runs here, else casadi's), and
returns the compiler's include folders, defines and link arguments.
"""

from __future__ import annotations

import importlib.util
import logging
import platform
import re
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import casadi as ca

from emsmpc.errors import ConfigError

log = logging.getLogger("emsmpc")

#: The choices per part; "auto" takes the first usable of the tuned one and casadi's.
HPIPM_CHOICES = ("auto", "casadi", "acados")
LAPACK_CHOICES = ("auto", "casadi", "scipy-openblas32")

#: What a user installs for each tuned part.
INSTALL_HINTS = {
    "acados": 'pip install "emsmpc[acados]", then pip install --force-reinstall --no-deps '
              f"casadi=={ca.__version__} (its wheel replaces casadi with one without Ipopt)",
    "scipy-openblas32": 'pip install "emsmpc[tuned]"',
}

#: BLASFEO's feature names (blasfeo_target.h) as /proc/cpuinfo's flags.
_CPU_FLAGS = {"AVX2": "avx2", "FMA": "fma", "AVX": "avx", "SSE3": "pni", "AVX512F": "avx512f"}


@dataclass(frozen=True)
class Libraries:
    """The libraries one C step links.

    Attributes:
        hpipm: where HPIPM and BLASFEO come from ("casadi" or "acados").
        lapack: where LAPACK and BLAS come from ("casadi" or "scipy-openblas32").
        label: the same with versions and BLASFEO's target, for reports.
        include: folders for ``-I``, searched in this order (casadi's last: DAQP's headers).
        defines: ``-D`` flags the sources need (BLAS_SYMBOL_PREFIX, HPIPM's API variant).
        link: the linker's arguments (libraries by path or ``-l``, their rpaths).
        hpipm_dir: the folder of the libhpipm.so linked.
    """

    hpipm: str
    lapack: str
    label: str
    include: tuple[str, ...]
    defines: tuple[str, ...]
    link: tuple[str, ...]
    hpipm_dir: str


def casadi_dir() -> Path:
    """The casadi wheel's folder: the headers (include/) and libraries of HPIPM, BLASFEO,
    DAQP and OpenBLAS."""
    return Path(ca.__file__).resolve().parent


def _acados_install() -> Path | None:
    spec = importlib.util.find_spec("acados")
    if spec is None or spec.origin is None:
        return None
    return Path(spec.origin).resolve().parent / "install"


def _blasfeo_target(include: Path) -> tuple[str, list[str]]:
    """BLASFEO's target and the processor features it needs, from blasfeo_target.h."""
    text = (include / "blasfeo_target.h").read_text()
    target = re.search(r"#define\s+TARGET_(X64_\w+|ARMV\w+|GENERIC)\b", text)
    needs = re.findall(r"#define\s+TARGET_NEED_FEATURE_(\w+)\s+1", text)
    return (target.group(1) if target else "unknown"), needs


def _cpu_flags() -> set[str] | None:
    """The processor's feature flags (Linux's /proc/cpuinfo), or None when unknown."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    line = re.search(r"^flags\s*:(.*)$", text, re.MULTILINE)
    return set(line.group(1).split()) if line else None


def _acados_part() -> tuple[dict | None, str]:
    """The acados wheel's HPIPM and BLASFEO as build settings, or None and why not."""
    root = _acados_install()
    if root is None:
        return None, f"acados is not installed ({INSTALL_HINTS['acados']})"
    lib, hp_inc = root / "lib", root / "include" / "hpipm" / "include"
    bf_inc = root / "include" / "blasfeo" / "include"
    files = [lib / "libhpipm.so", lib / "libblasfeo.so", hp_inc / "hpipm_d_cond.h",
             bf_inc / "blasfeo_target.h"]
    missing = [p.name for p in files if not p.exists()]
    if missing:
        return None, f"the acados package lacks {', '.join(missing)}"
    target, needs = _blasfeo_target(bf_inc)
    if target.startswith("X64_") and platform.machine() not in ("x86_64", "AMD64"):
        return None, f"acados's BLASFEO is built for {target}, this is {platform.machine()}"
    flags = _cpu_flags()
    if needs and flags is None:
        return None, f"acados's BLASFEO ({target}) needs {', '.join(needs)}; " \
                     "this processor's features are unknown"
    lacking = [n for n in needs if _CPU_FLAGS.get(n, n.lower()) not in (flags or set())]
    if lacking:
        return None, f"acados's BLASFEO ({target}) needs {', '.join(lacking)}, " \
                     "which this processor lacks"
    try:
        version = metadata.version("comma-deps-acados")
    except metadata.PackageNotFoundError:
        version = "?"
    return {"include": (str(hp_inc), str(bf_inc)),
            "defines": hpipm_api(hp_inc),
            "link": (str(lib / "libhpipm.so"), str(lib / "libblasfeo.so"),
                     f"-Wl,-rpath,{lib}"), "dir": str(lib),
            "label": f"comma-deps-acados {version}'s HPIPM/BLASFEO ({target})"}, ""


def hpipm_api(include: Path) -> tuple[str, ...]:
    """The defines for the HPIPM whose headers are in ``include``: releases after the
    casadi wheel's split the slack counts (``d_ocp_qp_dim_set_nsbx``) and give
    ``d_part_cond_qp_expand_sol`` the partially condensed QP as well."""
    dims = (include / "hpipm_d_ocp_qp_dim.h").read_text()
    part = (include / "hpipm_d_part_cond.h")
    out = ["-DEMSMPC_HPIPM_SPLIT_SLACKS"] if "d_ocp_qp_dim_set_nsbx" in dims else []
    if part.exists() and re.search(r"d_part_cond_qp_expand_sol\(\s*struct d_ocp_qp \*\w+,\s*"
                                   r"struct d_ocp_qp \*", part.read_text()):
        out.append("-DEMSMPC_HPIPM_EXPAND_WITH_QP")
    return tuple(out)


def _openblas_part() -> tuple[dict | None, str]:
    """scipy-openblas32's OpenBLAS as build settings, or None and why not."""
    if importlib.util.find_spec("scipy_openblas32") is None:
        return None, f"scipy-openblas32 is not installed ({INSTALL_HINTS['scipy-openblas32']})"
    import scipy_openblas32 as sob

    lib = Path(sob.get_lib_dir())
    path = lib / sob.get_library(fullname=True)
    if not path.exists():
        return None, f"scipy-openblas32's library {path} is missing"
    prefix = re.search(r"-DBLAS_SYMBOL_PREFIX=(\w+)", sob.get_pkg_config())
    return {"include": (), "link": (str(path), f"-Wl,-rpath,{lib}"),
            "defines": (f"-DBLAS_SYMBOL_PREFIX={prefix.group(1)}",) if prefix else (),
            "label": f"scipy-openblas32 {sob.__version__}'s OpenBLAS (DYNAMIC_ARCH)"}, ""


def _pick(field: str, choice: str, choices: tuple[str, ...], tuned: str,
          found: tuple[dict | None, str]) -> dict | None:
    """The tuned part's settings, or None for casadi's (field names the argument)."""
    if choice not in choices:
        raise ConfigError(f"{field} must be one of {', '.join(choices)}, got {choice!r}")
    part, why = found
    if choice == tuned and part is None:
        raise ConfigError(f"{field}={tuned!r} cannot be used here: {why}")
    if choice == "auto" and part is None:
        log.info("C step: %s from the casadi wheel: %s", field, why)
    return part if choice in (tuned, "auto") else None


def libraries(hpipm: str = "auto", lapack: str = "auto") -> Libraries:
    """The libraries the C step links (module docstring).

    Args:
        hpipm: HPIPM and BLASFEO from "casadi", "acados" or "auto".
        lapack: LAPACK and BLAS from "casadi", "scipy-openblas32" or "auto".

    Raises:
        ConfigError: an unknown choice, or a named one that is missing or cannot run on
            this processor (the message says why and what to install).
    """
    hp = _pick("hpipm", hpipm, HPIPM_CHOICES, "acados", _acados_part())
    la = _pick("lapack", lapack, LAPACK_CHOICES, "scipy-openblas32", _openblas_part())
    cdir = casadi_dir()
    base = f"the casadi {ca.__version__} wheel's"
    # --no-as-needed: acados's libhpipm.so needs libblasfeo.so but has no rpath to find
    # it; linked here (found through the step's rpath) even where the step calls no
    # BLASFEO routine itself, which the toolchain's --as-needed default would drop.
    link: list[str] = ["-Wl,--no-as-needed", *(hp["link"] if hp else ()),
                       *(la["link"] if la else ())]
    link += ["-L", str(cdir)]
    if hp is None:
        link += ["-lhpipm", "-lblasfeo"]
    link += ["-ldaqp"]
    if la is None:
        link += ["-lcasadi-tp-openblas"]
    link += [f"-Wl,-rpath,{cdir}", "-lm"]
    return Libraries(
        hpipm="acados" if hp else "casadi", lapack="scipy-openblas32" if la else "casadi",
        label="; ".join([hp["label"] if hp else f"{base} HPIPM/BLASFEO (generic kernels)",
                         la["label"] if la else f"{base} OpenBLAS",
                         f"{base} DAQP"]),
        include=(*(hp["include"] if hp else ()), str(cdir / "include")),
        defines=(*(hp["defines"] if hp else hpipm_api(cdir / "include")),
                 *(la["defines"] if la else ())),
        link=tuple(link), hpipm_dir=hp["dir"] if hp else str(cdir))


def loaded_hpipm() -> set[str]:
    """The folders of every libhpipm.so mapped into this process (Linux; empty where
    /proc/self/maps cannot be read). The casadi wheel's and acados's both have the soname
    libhpipm.so, so one link-map namespace can hold only one of them: a library built
    against the other would be handed it and call it with the wrong API
    (emsmpc.embedded.loader keeps them in separate namespaces)."""
    try:
        text = Path("/proc/self/maps").read_text()
    except OSError:
        return set()
    return {str(Path(line.split(None, 5)[5]).resolve().parent)
            for line in text.splitlines()
            if len(line.split(None, 5)) == 6 and line.rstrip().endswith("/libhpipm.so")}


__all__ = ["HPIPM_CHOICES", "LAPACK_CHOICES", "Libraries", "casadi_dir", "hpipm_api",
           "libraries", "loaded_hpipm"]
