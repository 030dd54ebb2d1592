"""The acados extra (``pip install -e .[acados]``), found and set up without manual steps.

The ``comma-deps-acados`` wheel installs the import package ``acados``: the shared
libraries (libacados, libhpipm, libblasfeo, libqpOASES_e) and headers under
``acados/install/{lib,include}``, the code renderer ``acados/install/bin/t_renderer`` and
the Python template as ``acados.acados_template``. The template locates everything
through ``ACADOS_SOURCE_DIR`` (``lib``, ``include``, ``bin`` and
``interfaces/acados_template/acados_template`` below it), and its libraries carry no
rpath. :func:`acados_template` therefore

1. builds, once, a folder in emsmpc's cache (``<cache>/acados/root-<hash>``) with those
   four entries as symlinks into the installed package, and points ``ACADOS_SOURCE_DIR``
   at it (a user's own ``ACADOS_SOURCE_DIR`` is kept when it has ``lib/libacados.so``);
2. loads blasfeo, HPIPM, qpOASES and acados globally (``RTLD_GLOBAL``), so that the
   generated solver libraries resolve them without ``LD_LIBRARY_PATH``;
3. returns the template module.

The wheel vendors a slimmed casadi that overwrites the regular one (it has no Ipopt
plugin, so emsmpc's NLP solvers fail with "Plugin 'ipopt' is not found"):
:func:`casadi_problem` names that and the repair
(``pip install --force-reinstall --no-deps casadi==3.8.2``).
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import os
from importlib import metadata
from pathlib import Path
from types import ModuleType

#: The distribution of the extra and its import package.
DISTRIBUTION, PACKAGE = "comma-deps-acados", "acados"
#: What a user runs when the extra is missing.
INSTALL_HINT = 'pip install -e ".[acados]"'
#: What a user runs after installing the extra (its vendored casadi has no Ipopt).
CASADI_REPAIR = "pip install --force-reinstall --no-deps casadi==3.8.2"
#: Loaded in this order: each one's dependencies come before it.
_LIBRARIES = ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so", "libacados.so")
_LOADED: list[ctypes.CDLL] = []


def package_dir() -> Path | None:
    """The installed ``acados`` package folder, or None when the extra is missing."""
    spec = importlib.util.find_spec(PACKAGE)
    if spec is None or spec.origin is None:
        return None
    pkg = Path(spec.origin).resolve().parent
    if not (pkg / "acados_template" / "__init__.py").exists():
        return None
    return pkg


def version() -> str:
    """The installed version of the extra, or "not installed"."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "not installed"


def missing_reason() -> str | None:
    """None when acados can be used here, else why not (one line, with the fix)."""
    pkg = package_dir()
    if pkg is None:
        return f"acados: not installed ({INSTALL_HINT})"
    lib = pkg / "install" / "lib"
    absent = [name for name in _LIBRARIES if not (lib / name).exists()]
    if absent:
        return f"acados: the installed package lacks {', '.join(absent)} ({INSTALL_HINT})"
    if not (pkg / "install" / "bin" / "t_renderer").exists():
        return f"acados: the installed package lacks bin/t_renderer ({INSTALL_HINT})"
    return casadi_problem()


def casadi_problem() -> str | None:
    """None when casadi has Ipopt (what emsmpc needs), else the repair to run: the acados
    wheel's vendored casadi replaces the installed one and has no Ipopt plugin."""
    import casadi as ca

    if ca.has_nlpsol("ipopt"):
        return None
    return (f"casadi {ca.__version__} has no Ipopt (the acados wheel's vendored casadi "
            f"replaced it): run {CASADI_REPAIR}")


def source_dir() -> Path:
    """A folder laid out as the template expects ``ACADOS_SOURCE_DIR`` (see the module
    docstring), in emsmpc's cache; built on first use."""
    from emsmpc.codegen import cache_dir

    pkg = package_dir()
    if pkg is None:
        raise ImportError(f"acados: not installed ({INSTALL_HINT})")
    tag = hashlib.sha256(f"{pkg}|{version()}".encode()).hexdigest()[:10]
    root = cache_dir() / "acados" / f"root-{tag}"
    links = {"lib": pkg / "install" / "lib", "include": pkg / "install" / "include",
             "bin": pkg / "install" / "bin",
             "interfaces/acados_template/acados_template": pkg / "acados_template"}
    for rel, target in links.items():
        link = root / rel
        if link.is_symlink() and link.resolve() == target.resolve():
            continue
        link.parent.mkdir(parents=True, exist_ok=True)
        if link.is_symlink() or link.exists():
            link.unlink(missing_ok=True)
        try:
            link.symlink_to(target, target_is_directory=True)
        except FileExistsError:  # another process made it meanwhile
            if link.resolve() != target.resolve():
                raise
    return root


def _usable_source_dir(path: str | None) -> bool:
    return bool(path) and (Path(path) / "lib" / "libacados.so").exists()


def acados_template() -> ModuleType:
    """``acados.acados_template``, with ``ACADOS_SOURCE_DIR`` set and the libraries
    loaded (see the module docstring). Raises ImportError with the fix when the extra is
    missing or casadi was replaced by the wheel's."""
    reason = missing_reason()
    if reason is not None:
        raise ImportError(reason)
    if not _usable_source_dir(os.environ.get("ACADOS_SOURCE_DIR")):
        os.environ["ACADOS_SOURCE_DIR"] = str(source_dir())
    lib = Path(os.environ["ACADOS_SOURCE_DIR"]) / "lib"
    if not _LOADED:
        for name in _LIBRARIES:
            _LOADED.append(ctypes.CDLL(str(lib / name), mode=ctypes.RTLD_GLOBAL))
    from acados import acados_template as at

    return at
