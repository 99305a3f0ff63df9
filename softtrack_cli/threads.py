"""Thread counts of the native libraries: BLAS and OpenMP on one thread unless the user chose.

The command line (and every bench script) runs inside :func:`thread_limits`.
"""

from __future__ import annotations

import os


#: Environment variables with which a user sets the BLAS/OpenMP thread count himself; when
#: none is set, the command line runs BLAS and OpenMP on :data:`DEFAULT_BLAS_THREADS` thread(s).
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: BLAS and OpenMP threads of a command when the user did not choose. One: the heavy work is
#: sparse solves and products (CHOLMOD's supernodal solves call BLAS on small blocks, where a
#: second thread spun on the other core: 19 s of system time in a 25 s simulate stage, and
#: numpy's eigh in stage bound took 2.3 s instead of 0.11 s while another job held that
#: core; CHOLMOD's OpenMP threads spun the same way, 8-10 s of system time in a 14 s bound
#: stage), and a fixed thread count keeps the floating-point results independent of the
#: machine's cores (docs/ci.md on regenerating gains in CI). The CHOLMOD inside cvxopt's wheel
#: (the default install's sparse Cholesky) links an OpenBLAS built without threads, so it runs
#: one thread whatever is set; the pin matters for numpy's and SciPy's OpenBLAS and for
#: scikit-sparse's system BLAS and OpenMP (the ``fast`` extra).
DEFAULT_BLAS_THREADS = 1


def thread_limits():
    """A context that pins BLAS and OpenMP to :data:`DEFAULT_BLAS_THREADS` unless the user
    set a count.

    Libraries already loaded (numpy's OpenBLAS) are limited through threadpoolctl; those
    loaded later, when a stage imports its solvers (the BLAS and OpenMP runtime that
    scikit-sparse's CHOLMOD links), read the environment variables set here when they load.
    """
    import contextlib

    if any(os.environ.get(v) for v in BLAS_THREAD_VARIABLES):
        return contextlib.nullcontext()
    for variable in BLAS_THREAD_VARIABLES:
        os.environ[variable] = str(DEFAULT_BLAS_THREADS)
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=DEFAULT_BLAS_THREADS)
