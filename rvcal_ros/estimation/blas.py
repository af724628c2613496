"""
One BLAS thread for a calibration's many small products (OpenBLAS; elsewhere nothing).

A calibration's matrices are small (some tens of parameters, some hundred rows): the
identifiability's QR factorisations; the advice's I-optimal exchange multiplies such
matrices thousands of times. OpenBLAS splits a product above a size among its threads
(about 70 columns: a UR5e's 63 robot parameters and a pivot's crossed it), and on a
machine whose cores are busy each split waits for a core: measured on two loaded cores,
0.6 s for what one thread does in 0.04 s; a warm UR5e calibrate 0.75-1.1 s CPU, 0.45 s
with one thread. :func:`one_thread` runs a block with one BLAS thread and gives the
count back after; the products are the same (each element is one thread's dot product).
"""
from __future__ import annotations

import contextlib
import ctypes
import glob
import os
import threading

_NAMES = (('scipy_openblas_get_num_threads64_', 'scipy_openblas_set_num_threads64_'),
          ('scipy_openblas_get_num_threads', 'scipy_openblas_set_num_threads'),
          ('openblas_get_num_threads64_', 'openblas_set_num_threads64_'),
          ('openblas_get_num_threads', 'openblas_set_num_threads'))
_api: list = []


def _openblas():
    """Return numpy's OpenBLAS (get, set) thread-count functions, or None."""
    if _api:
        return _api[0]
    found = None
    try:
        import numpy
        here = os.path.dirname(numpy.__file__)
        for path in sorted(glob.glob(os.path.join(here, '..', 'numpy.libs', '*openblas*'))
                           + glob.glob(os.path.join(here, '.dylibs', '*openblas*'))):
            lib = ctypes.CDLL(path)
            for get, put in _NAMES:
                if hasattr(lib, get) and hasattr(lib, put):
                    found = (getattr(lib, get), getattr(lib, put))
                    break
            if found:
                break
    except OSError:                       # not loadable here: the default stays
        found = None
    _api.append(found)
    return found


_lock = threading.Lock()
_held = [0, 0]                    # blocks inside one_thread, the count before the first


@contextlib.contextmanager
def one_thread():
    """
    Run the block with one OpenBLAS thread (nothing when numpy's BLAS is another).

    Nested and concurrent blocks (a node's status thread beside a calibration) share the
    setting; the last to leave gives the count back.
    """
    api = _openblas()
    if api is None:
        yield
        return
    get, put = api
    with _lock:
        if _held[0] == 0:
            _held[1] = int(get())
            put(1)
        _held[0] += 1
    try:
        yield
    finally:
        with _lock:
            _held[0] -= 1
            if _held[0] == 0:
                put(_held[1])
