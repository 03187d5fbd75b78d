"""One BLAS thread: the numerical code's matrices are small, and threads only stall on them.

Numpy's and SciPy's OpenBLAS start one thread per core. On the matrices of this package (a
window QP has ~80 columns, a ProMP ~70) a second thread gains nothing, and where the other
cores are busy (the other nodes, a simulator, a test run) each call waits for the
descheduled thread: one MPC window measured 0.29 s on one thread and 11.9 s on two, with the
second core of a 2-core machine loaded. :func:`one_blas_thread` limits every loaded BLAS
library (threadpoolctl); without threadpoolctl (it has no rosdep key) it does nothing.
"""

from contextlib import nullcontext

# the libraries to limit are loaded before the controller (made once) scans for them
import numpy  # noqa: F401
import scipy.linalg  # noqa: F401

try:
    from threadpoolctl import ThreadpoolController
except ImportError:   # pragma: no cover - the package's requirements install it
    ThreadpoolController = None

_CONTROLLER = []   # made on first use: it scans the loaded libraries


def one_blas_thread():
    """Return a context manager in which BLAS and LAPACK run on one thread.

    On exit the previous thread counts are restored. The limit is process-wide: callers in
    several threads at once may leave it at one thread (which only costs large products a
    second core). A null context without threadpoolctl.
    """
    if ThreadpoolController is None:
        return nullcontext()
    if not _CONTROLLER:
        _CONTROLLER.append(ThreadpoolController())
    return _CONTROLLER[0].limit(limits=1, user_api='blas')
