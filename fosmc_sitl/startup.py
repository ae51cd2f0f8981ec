"""Process start-up helpers for the programs that fly (fosmc-sim, the vehicle): import-graph
shortcuts that change no number, only what a process loads before its first period.

These act on the interpreter (sys.modules), so only a program's entry point calls them,
never the science itself.
"""
from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path

__all__ = ["light_blas_check"]

_BLAS = "scipy.linalg.cython_blas"


def light_blas_check() -> bool:
    """Load scipy's cython_blas extension by itself, so that numba's BLAS check finds it
    loaded; True when it is (now or before).

    numba's first compiled-cache load imports numba.np.arraymath, which checks that a BLAS
    exists with `import scipy.linalg.cython_blas` (numba.np.linalg.ensure_blas): that runs
    scipy/linalg/__init__.py, which imports all of scipy.linalg and, through
    scipy._lib._array_api, numpy.f2py, numpy.testing and numpy.ma (0.1 s of a warm 10-minute
    fosmc-sim run, 2-3 ms for the extension alone). The extension needs none of that: it
    only links scipy's OpenBLAS and exports its function pointers, which is all numba reads
    from it. The module in sys.modules is scipy's own, loaded from scipy's own file, so a
    later `import scipy.linalg` (a cold SOE build) imports the package as usual and finds
    this submodule. Anything unexpected (no scipy, another layout, a failing load) leaves
    everything as it was: numba then imports scipy.linalg itself."""
    if _BLAS in sys.modules:
        return True
    if "scipy.linalg" in sys.modules:  # already paid for: import the submodule normally
        return False
    try:
        import scipy  # the top-level package only (numba imports it anyway)

        folder = Path(scipy.__path__[0]) / "linalg"
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            path = folder / f"cython_blas{suffix}"
            if path.is_file():
                break
        else:
            return False
        spec = importlib.util.spec_from_file_location(_BLAS, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[_BLAS] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[_BLAS]
            raise
        return True
    except Exception:
        return False
