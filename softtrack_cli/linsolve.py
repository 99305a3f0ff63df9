"""Sparse factorisations: factorise once, solve many times.

Backends, chosen by ``factorize(..., backend=...)``:

- ``"cholmod"``: supernodal sparse Cholesky from SuiteSparse through scikit-sparse
  (optional extra ``softtrack[fast]``, built against the system's SuiteSparse and BLAS);
  for real symmetric positive definite matrices.
- ``"cvxopt"``: the same CHOLMOD (supernodal, AMD ordering) as shipped inside the cvxopt
  wheel, a default dependency (the SDP solvers use it too): no system package. Real
  symmetric positive definite matrices. Its solve takes one right-hand side at a time, so
  ``k`` of them cost ``k`` solves (bench/bench_linsolve.py).
- ``"splu"``: SciPy's SuperLU with the ``MMD_AT_PLUS_A`` ordering, which is 2-3x faster than
  COLAMD on 3-D elasticity matrices. Always available; handles complex and unsymmetric
  matrices (the shifted solves of method.md §2).
- ``"auto"``: the backend named by the environment variable :data:`BACKEND_VARIABLE` when it
  is set, else the first installed backend of :data:`CHOLESKY_PREFERENCE`; SuperLU for
  complex matrices and for matrices not declared SPD, whatever the variable says.

Only SuperLU releases the GIL while it solves (model/plant.py splits a step's columns
between threads for it); CHOLMOD through scikit-sparse or cvxopt holds it.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import NumericalError, ParameterError

try:  # optional fast backend (extra "fast": needs SuiteSparse headers to build)
    from sksparse.cholmod import cholesky as _cholmod_cholesky  # type: ignore

    HAVE_CHOLMOD = True
except Exception:  # pragma: no cover - depends on the machine
    _cholmod_cholesky = None
    HAVE_CHOLMOD = False

try:  # a default dependency (a wheel with SuiteSparse inside)
    import cvxopt as _cvxopt  # type: ignore
    import cvxopt.cholmod as _cvxopt_cholmod  # type: ignore

    HAVE_CVXOPT = True
except Exception:  # pragma: no cover - depends on the machine
    _cvxopt = _cvxopt_cholmod = None
    HAVE_CVXOPT = False

#: Environment variable that names the backend ``"auto"`` uses for SPD matrices (one of
#: :data:`BACKENDS`); unset or empty: the first installed of :data:`CHOLESKY_PREFERENCE`.
BACKEND_VARIABLE = "SOFTTRACK_SPARSE_BACKEND"

#: Every backend name ``factorize`` accepts besides ``"auto"``.
BACKENDS: tuple[str, ...] = ("cholmod", "cvxopt", "splu")

#: Cholesky backends in the order ``"auto"`` prefers them for real SPD matrices. scikit-sparse
#: first: with the system's OpenBLAS its multi-column solves take all columns at once (4
#: columns on the trunk: 0.83 ms against cvxopt's 1.24 ms; 7 on a 31k-DOF trunk: 37 ms
#: against 99 ms), where cvxopt solves them one by one; the factorisations are as fast
#: (bench/bench_linsolve.py). On the trunk pipeline the two took the same CPU time (paired
#: runs, ratio 1.01), so the order matters for larger models only.
CHOLESKY_PREFERENCE: tuple[str, ...] = ("cholmod", "cvxopt")

_INSTALLED = {"cholmod": HAVE_CHOLMOD, "cvxopt": HAVE_CVXOPT, "splu": True}
_INSTALL_HINT = {
    "cholmod": "pip install 'softtrack[fast]' (after apt-get install libsuitesparse-dev)",
    "cvxopt": "pip install cvxopt",
}


def installed_backends() -> tuple[str, ...]:
    """The backends of :data:`BACKENDS` that can be used on this machine."""
    return tuple(b for b in BACKENDS if _INSTALLED[b])


def resolve_backend(backend: str = "auto", *, spd: bool = True, is_complex: bool = False) -> str:
    """The backend :func:`factorize` uses for a matrix of that kind.

    ``"auto"`` reads :data:`BACKEND_VARIABLE`; a Cholesky backend it names is used for real
    SPD matrices only (SuperLU otherwise, as without the variable).

    Raises
    ------
    ParameterError
        ``backend`` is neither ``"auto"`` nor one of :data:`BACKENDS`; or it is ``"auto"`` and
        the variable names an unknown backend or one that is not installed.
    """
    if backend != "auto":
        if backend not in BACKENDS:
            raise ParameterError("backend", f"unknown sparse backend {backend!r}; use 'auto' or one of "
                                            f"{', '.join(BACKENDS)}")
        return backend
    chosen = os.environ.get(BACKEND_VARIABLE, "").strip()
    if chosen:
        if chosen not in BACKENDS:
            raise ParameterError("backend", f"environment variable {BACKEND_VARIABLE}={chosen!r}: unknown "
                                 f"sparse backend; use one of {', '.join(BACKENDS)} (or unset it)")
        if not _INSTALLED[chosen]:
            raise ParameterError("backend", f"environment variable {BACKEND_VARIABLE}={chosen!r}: that "
                                 f"backend is not installed ({_INSTALL_HINT[chosen]}); installed: "
                                 f"{', '.join(installed_backends())}")
        candidates: tuple[str, ...] = (chosen,)
    else:
        candidates = CHOLESKY_PREFERENCE
    if spd and not is_complex:
        for name in candidates:
            if name != "splu" and _INSTALLED[name]:
                return name
    return "splu"


@dataclass(frozen=True)
class Factor:
    """A factorised sparse matrix ``A`` that solves ``A x = b``.

    Attributes
    ----------
    shape : tuple of int
        ``(n, n)``.
    backend : str
        One of :data:`BACKENDS`.
    dtype : numpy dtype
        ``float64`` or ``complex128``.
    """

    shape: tuple[int, int]
    backend: str
    dtype: np.dtype
    _solve: Callable[[np.ndarray], np.ndarray]

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve ``A x = rhs``.

        Parameters
        ----------
        rhs : (n,) or (n, k) array
            One or several right-hand sides (several share the factor: pass them together).

        Returns
        -------
        x : array of the shape of ``rhs``
        """
        rhs = np.asarray(rhs)
        if rhs.shape[0] != self.shape[0]:
            raise ValueError(f"rhs has {rhs.shape[0]} rows, the matrix has {self.shape[0]}")
        if np.iscomplexobj(rhs) and self.dtype != np.complex128:
            return self._solve(np.ascontiguousarray(rhs.real)) + 1j * self._solve(
                np.ascontiguousarray(rhs.imag)
            )
        return self._solve(rhs)


def factorize(matrix: sp.spmatrix, *, spd: bool = False, backend: str = "auto",
              permc_spec: str = "MMD_AT_PLUS_A") -> Factor:
    """Factorise a square sparse matrix once.

    Parameters
    ----------
    matrix : (n, n) sparse
        Real or complex.
    spd : bool
        Declare the matrix symmetric positive definite (allows Cholesky).
    backend : {"auto", "cholmod", "cvxopt", "splu"}
        See the module notes; ``"auto"`` goes through :func:`resolve_backend`.
    permc_spec : str
        SuperLU column ordering (``"MMD_AT_PLUS_A"`` suits real 3-D elasticity matrices,
        ``"COLAMD"`` complex shifted ones; see ``model/descriptor.py``).

    Returns
    -------
    Factor

    Raises
    ------
    NumericalError
        When the factorisation breaks down (singular or, for Cholesky, not positive definite),
        or a Cholesky backend is asked for a complex or non-SPD matrix, or is not installed.
    ParameterError
        :data:`BACKEND_VARIABLE` names an unknown or missing backend.
    """
    A = sp.csc_matrix(matrix)
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"factorize needs a square matrix, got {A.shape}")
    is_complex = np.iscomplexobj(A.data)
    backend = resolve_backend(backend, spd=spd, is_complex=is_complex)
    if backend == "splu":
        return _splu(A, is_complex, permc_spec)
    if not _INSTALLED[backend]:
        raise NumericalError(f"backend {backend!r} is not installed: {_INSTALL_HINT[backend]}")
    if is_complex or not spd:
        raise NumericalError(f"backend {backend!r} needs a real symmetric positive definite matrix")
    A = sp.csc_matrix(A, dtype=np.float64)
    return _cholmod(A) if backend == "cholmod" else _cvxopt_factor(A)


def _not_pd(detail) -> NumericalError:
    return NumericalError(f"sparse Cholesky failed: the matrix is not positive definite ({detail})")


def _splu(A: sp.csc_matrix, is_complex: bool, permc_spec: str) -> Factor:
    try:
        lu = spla.splu(A, permc_spec=permc_spec)
    except RuntimeError as exc:
        raise NumericalError(f"sparse LU failed (singular matrix?): {exc}") from exc
    dtype = np.dtype(np.complex128 if is_complex else np.float64)

    def _solve(b: np.ndarray) -> np.ndarray:
        return lu.solve(np.asarray(b, dtype=dtype if is_complex else np.result_type(b, float)))

    return Factor(A.shape, "splu", dtype, _solve)


def _cholmod(A: sp.csc_matrix) -> Factor:
    try:
        with warnings.catch_warnings():
            # CHOLMOD reports "not positive definite" as a warning in supernodal mode
            warnings.simplefilter("error")
            factor = _cholmod_cholesky(A)
            pivots = factor.D()  # simplicial mode factorises LDLᵀ without complaint
    except Exception as exc:  # CholmodNotPositiveDefiniteError, CholmodWarning
        raise _not_pd(exc) from None
    if not np.all(pivots > 0):
        raise _not_pd(f"{int(np.sum(pivots <= 0))} non-positive pivots")

    def _solve(b: np.ndarray) -> np.ndarray:
        return factor(np.asarray(b, dtype=np.float64))

    return Factor(A.shape, "cholmod", np.dtype(np.float64), _solve)


#: cvxopt's CHOLMOD options for :func:`factorize`: supernodal ``LLᵀ`` (which stops at a
#: non-positive pivot, where a simplicial ``LDLᵀ`` would factorise an indefinite matrix
#: without complaint) and nothing printed. cvxopt keeps its options in one module-wide dict;
#: they are set for the factorisation and restored after it.
CVXOPT_OPTIONS: dict[str, int] = {"supernodal": 2, "print": 0}


def _cvxopt_factor(A: sp.csc_matrix) -> Factor:
    """cvxopt's CHOLMOD: the lower triangle as a cvxopt ``spmatrix`` (COO, int64 indices,
    float64), right-hand sides as column-major cvxopt matrices, solved in place."""
    n = A.shape[0]
    L = sp.tril(A, format="coo")
    M = _cvxopt.spmatrix(_cvxopt.matrix(np.ascontiguousarray(L.data, dtype=np.float64)),
                         _cvxopt.matrix(L.row.astype(np.int64)), _cvxopt.matrix(L.col.astype(np.int64)),
                         (n, n))
    options = _cvxopt_cholmod.options
    saved = dict(options)
    options.update(CVXOPT_OPTIONS)
    try:
        F = _cvxopt_cholmod.symbolic(M, uplo="L")
        _cvxopt_cholmod.numeric(M, F)
    except ArithmeticError as exc:  # the column of the first non-positive pivot
        raise _not_pd(f"CHOLMOD stopped at a non-positive pivot ({exc})") from None
    finally:
        options.clear()
        options.update(saved)

    def _solve(b: np.ndarray) -> np.ndarray:
        B = _cvxopt.matrix(np.asfortranarray(b, dtype=np.float64))  # a copy: b is left alone
        _cvxopt_cholmod.solve(F, B)
        return np.array(B).reshape(b.shape)

    return Factor(A.shape, "cvxopt", np.dtype(np.float64), _solve)
