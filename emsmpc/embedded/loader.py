"""A built C step loaded into this Python process, beside the HPIPM casadi already uses.

The casadi wheel's HPIPM and the acados wheel's are both ``libhpipm.so`` (their soname),
with different APIs. The dynamic loader keeps one library per soname in a namespace: a
step built against acados's HPIPM, loaded where casadi's is loaded (casadi's HPIPM
plugin, or an earlier step), would be handed casadi's and call it with the wrong
arguments; the other way round breaks casadi. So :func:`load` puts a step whose HPIPM is
not the one in the process's main namespace into a namespace of its own (glibc's
``dlmopen``), one per HPIPM folder, shared by every step built against it. Without
``dlmopen`` (not glibc) such a step is refused with a message instead.

The standalone harness and a user's C program link one HPIPM and need none of this.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from types import SimpleNamespace

from emsmpc.embedded.libraries import casadi_dir, loaded_hpipm

_D = ctypes.POINTER(ctypes.c_double)
_P = ctypes.c_void_p

#: The C API (emsmpc_rti.h): name -> (return type, argument types).
SIGNATURES: dict[str, tuple[type | None, list[type]]] = {
    "emsmpc_rti_create": (_P, [_D, _D]),
    "emsmpc_rti_free": (None, [_P]),
    "emsmpc_rti_prepare": (ctypes.c_int, [_P, _D, _D, _D]),
    "emsmpc_rti_prepare_at": (ctypes.c_int, [_P, _D, _D, _D, _D, _D]),
    "emsmpc_rti_feedback": (ctypes.c_int, [_P, _D, _D, _D]),
    "emsmpc_rti_iterations": (ctypes.c_int, [_P]),
    "emsmpc_rti_exitflag": (ctypes.c_int, [_P]),
    "emsmpc_rti_w": (_D, [_P]),
    "emsmpc_rti_solution": (_D, [_P]),
}

_LM_ID_NEWLM, _RTLD_NOW, _RTLD_DI_LMID = -1, 2, 1
#: HPIPM folder -> the link-map id of the namespace made for it.
_NAMESPACES: dict[str, int] = {}
#: Library path -> its handle (libraries stay loaded: their functions may still be held).
_HANDLES: dict[str, int] = {}


def _libc() -> ctypes.CDLL | None:
    """The C library's dynamic-loading functions, or None without dlmopen."""
    libc = ctypes.CDLL(None)
    if not hasattr(libc, "dlmopen"):
        return None
    libc.dlmopen.restype, libc.dlmopen.argtypes = _P, [ctypes.c_long, ctypes.c_char_p,
                                                        ctypes.c_int]
    libc.dlsym.restype, libc.dlsym.argtypes = _P, [_P, ctypes.c_char_p]
    libc.dlinfo.restype, libc.dlinfo.argtypes = ctypes.c_int, [_P, ctypes.c_int, _P]
    libc.dlerror.restype = ctypes.c_char_p
    return libc


def namespaces() -> dict[str, int]:
    """A copy of the namespaces made so far: HPIPM folder -> link-map id."""
    return dict(_NAMESPACES)


def load(library: Path, hpipm_dir: str) -> SimpleNamespace:
    """The C API of ``library`` (built against the libhpipm.so in ``hpipm_dir``) as
    ctypes functions, one attribute per entry of :data:`SIGNATURES`.

    Raises:
        RuntimeError: the library needs another HPIPM than the one loaded and this C
            library has no dlmopen, or dlmopen failed (its message).
    """
    own = str(Path(hpipm_dir).resolve())
    foreign = loaded_hpipm() - {own} - set(_NAMESPACES)  # in the main namespace
    main_ok = own == str(casadi_dir().resolve()) and not foreign and own not in _NAMESPACES
    libc = None if main_ok else _libc()
    if main_ok or (libc is None and not foreign and own not in _NAMESPACES):
        lib = ctypes.CDLL(str(library))
        fns = {name: getattr(lib, name) for name in SIGNATURES}
        for name, (res, args) in SIGNATURES.items():
            fns[name].restype, fns[name].argtypes = res, args
        return SimpleNamespace(**fns)
    if libc is None:
        raise RuntimeError(
            f"this process already uses the HPIPM in {sorted(foreign)[0]}, and this C step "
            f"was built against the one in {own}; both are libhpipm.so and this C library "
            "has no dlmopen to keep them apart: build the step against the loaded one "
            "(libraries(hpipm=...)), or run it in its own process (the harness)")
    key = str(Path(library).resolve())
    handle = _HANDLES.get(key)
    if handle is None:
        lmid = _NAMESPACES.get(own, _LM_ID_NEWLM)
        handle = libc.dlmopen(lmid, key.encode(), _RTLD_NOW)
        if not handle:
            raise RuntimeError(f"dlmopen of {key} failed: {libc.dlerror().decode()}")
        if own not in _NAMESPACES:
            got = ctypes.c_long()
            libc.dlinfo(handle, _RTLD_DI_LMID, ctypes.byref(got))
            _NAMESPACES[own] = got.value
        _HANDLES[key] = handle
    fns = {}
    for name, (res, args) in SIGNATURES.items():
        addr = libc.dlsym(handle, name.encode())
        if not addr:
            raise RuntimeError(f"{key} has no {name}")
        fns[name] = ctypes.CFUNCTYPE(res, *args)(addr)
    return SimpleNamespace(**fns)


__all__ = ["SIGNATURES", "load", "namespaces"]
