"""Work-around for pythonfmu's exit-time use-after-free (:func:`guard_exit`).

pythonfmu's library keeps its interpreter guard in a static std::shared_ptr (``pyState``) and resets it from
an ELF destructor (onLibraryUnload -> finalizePythonInterpreter). The library is never unloaded (its
GNU_UNIQUE symbols make glibc mark it NODELETE, so fmi2FreeInstance + dlclose do not help), so at exit() the
C++ static destructor of ``pyState`` runs first (an exit handler) and frees the guard, and the ELF destructor
then writes into the freed block: heap corruption ("corrupted double-linked list", "free(): corrupted unsorted
chunks") in some exits of a Python host and in every exit of a C host, where pythonfmu started the
interpreter. The work-around registers finalizePythonInterpreter itself (a ``void (void)`` C function) as an
exit handler: registered after the library's statics, it runs before them and empties ``pyState`` while it is
alive (in a C host this is also where pythonfmu finalises the interpreter, as it would have); the later
destructor and ELF destructor then find it empty. The library is pinned (RTLD_NODELETE) so that the handler
can never outlive it. Each FMU has its own copy of the library (binaries/<platform>/<modelIdentifier>.so) and
of this module, so each registers its own handler.
"""

from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path

__all__ = ["EXIT_GUARDED", "guard_exit"]

EXIT_GUARDED: list[str] = []  # libraries whose guard release is registered (read by tests)


def guard_exit(resources: str | None, model_identifier: str) -> None:
    """Register pythonfmu's ``finalizePythonInterpreter`` as a C exit handler, once per FMU library.

    Parameters
    ----------
    resources : str or None
        The FMU's resources folder (pythonfmu passes it to the instance); None or '' outside an FMU: nothing.
    model_identifier : str
        The FMU's model identifier, the file stem of its library.
    """
    if sys.platform != "linux" or not resources:
        return
    lib_path = str(Path(resources).parent / "binaries" / "linux64" / f"{model_identifier}.so")
    if lib_path in EXIT_GUARDED or not os.path.isfile(lib_path):
        return
    try:  # only the library already loaded by the host; pinned so that it is never unmapped before exit
        lib = ctypes.CDLL(lib_path, mode=os.RTLD_NOW | os.RTLD_NOLOAD | os.RTLD_NODELETE)
        release = ctypes.cast(lib.finalizePythonInterpreter, ctypes.c_void_p)
        register = ctypes.CDLL(None)["__cxa_atexit"]
    except (OSError, AttributeError):
        return
    register.argtypes, register.restype = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p], ctypes.c_int
    # __cxa_atexit(f, arg, dso): f(arg) at exit. f takes no argument; the x86-64 and AArch64 calling conventions
    # let a function ignore an argument passed in a register. dso NULL: run at exit, not at a dlclose.
    if register(release, None, None) == 0:
        EXIT_GUARDED.append(lib_path)
