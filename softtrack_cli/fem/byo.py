"""Bring your own model: read ``M``, ``K``, ``D``, ``H``, ``C`` from files (method.md §2).

File formats (chosen by extension, or by content for ``.txt``):

- Matrix Market (``.mtx``, ``.mm``, optionally ``.gz``), read with ``scipy.io.mmread``;
  coordinate (sparse) or array (dense). A dense ``n × 1`` mass file is read as the
  diagonal of a lumped mass.
- SOFA's text dump of a ``BaseMatrix`` (``.txt``), as written by ``SparseLDLSolver``'s
  ``savingMatrixToFile`` (older SOFA) and by ``GlobalSystemMatrixExporter`` with
  ``format="txt"``: the whole matrix, dense, one bracketed row per line,
  ``[`` newline ``[ a00 a01 … ]`` newline ``[ a10 a11 … ]`` … `` ]``, numbers as C++
  streams print them (``std::scientific`` in the solver's dump, default notation in the
  exporter; the number of digits is the component's ``precision``).
- SOFA's CSV dump (``.csv``, ``GlobalSystemMatrixExporter`` with ``format="csv"``): one row
  per line, comma-separated.

What SOFA dumps is the *system* matrix of its implicit Euler step,
``S = (1 + h a_M) M + (h a_K + h²) K = M + h D + h² K`` (51) for Rayleigh damping, with the
DOFs of projective constraints (``FixedProjectiveConstraint``) replaced by unit rows and
columns. ``M`` and ``K`` cannot be separated from one ``S``. Accepted inputs:

1. ``mass`` and ``stiffness`` files, plus a ``damping`` file, the Rayleigh coefficients, or
   a damping ratio at two modes or frequencies;
2. one ``S`` dump (with its step ``h``), a ``mass`` file and the Rayleigh coefficients
   (``K = (S − (1 + h a_M) M) / (h a_K + h²)``);
3. one ``S`` dump, a ``stiffness`` file and the Rayleigh coefficients
   (``M = (S − (h a_K + h²) K) / (1 + h a_M)``);
4. two ``S`` dumps at different steps ``h₁ ≠ h₂`` and the Rayleigh coefficients (a 2×2
   solve per entry);
5. one ``S`` dump, a ``mass`` and a ``stiffness`` file (general damping
   ``D = (S − M − h² K) / h``; the model's Rayleigh coefficients are then NaN).

Write dumps with many digits (SOFA ``precision`` of 12 or more): ``K`` recovered from ``S``
inherits the relative rounding of the file, amplified by ``‖S‖ / (h² ‖K‖)``.

Fixed DOFs: pass ``fixed_dofs`` (indices in the files' numbering), or, with an ``S`` dump,
let them be found as its unit rows (``S[i, :] = e_i``, SOFA's projective constraints). ``H``
and the outputs matrix may have either all the files' DOFs as columns or only the free ones.

Outputs: one file of output rows (``p × N``) with a name per row (``tip.x``, ``encoder1``,
...); the cable rows of ``H`` are available under the cable names. ``C_m`` and ``C_t`` are
then built from names and combinations exactly as for a mesh (:mod:`.outputs`).
"""

from __future__ import annotations

import gzip
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import scipy.io
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError, NumericalError
from ..linsolve import factorize, resolve_backend
from .build import cable_tensions
from .outputs import AXES, OutputCombination, OutputRows, build_output_matrix
from .types import MechanicalModel

Progress = Callable[[str, float], None]

#: Largest asymmetry ``max|A − Aᵀ| / max|A|`` accepted for M, K, D, S: a symmetric matrix
#: printed with 6 significant digits (SOFA's default precision) has identical mirrored
#: entries, so anything above 1e-6 is a wrong file, not rounding.
SYMMETRY_RTOL = 1e-6

#: Relative size below which a recovered M or K entry is rounding noise of the dump (and
#: dropped): the files carry at most 17 significant digits.
DROP_RTOL = 1e-14

#: Sizes up to which positive definiteness of M is checked by a dense Cholesky when no sparse
#: Cholesky is installed (above, by the sign of the smallest Lanczos eigenvalue).
DENSE_CHECK_MAX = 2000

_TOKEN = re.compile(r"\[|\]|[^\s\[\]]+")


@dataclass(frozen=True)
class SystemDump:
    """A dump of the implicit-Euler system matrix ``S = M + h D + h² K`` (51).

    Attributes
    ----------
    path : str or Path
        SOFA ``.txt`` / ``.csv`` dump or Matrix Market file.
    h : float, s
        The time step the dump was written with.
    """

    path: str | Path
    h: float


def _open_text(path: Path):
    if path.suffix == ".gz":
        return gzip.open(path, "rt")
    return open(path, "r")


def _read_sofa_txt(path: Path) -> sp.csr_matrix:
    """Read SOFA's bracketed dense dump, one row at a time, keeping the non-zeros."""
    rows_i: list[np.ndarray] = []
    rows_j: list[np.ndarray] = []
    rows_v: list[np.ndarray] = []
    depth = 0
    closed = False
    row_tokens: list[str] = []
    n_rows = 0
    n_cols = None
    with _open_text(path) as f:
        for line_no, line in enumerate(f, start=1):
            for tok in _TOKEN.findall(line):
                if closed:
                    raise InputError(f"{path}: line {line_no}: text after the closing ']' of the matrix")
                if tok == "[":
                    depth += 1
                    if depth > 2:
                        raise InputError(f"{path}: line {line_no}: unexpected '[' inside a row")
                    row_tokens = []
                elif tok == "]":
                    if depth == 2:
                        try:
                            values = np.array(row_tokens, dtype=float)
                        except ValueError as exc:
                            raise InputError(f"{path}: line {line_no}: row {n_rows}: {exc}") from exc
                        if n_cols is None:
                            n_cols = values.size
                        elif values.size != n_cols:
                            raise InputError(
                                f"{path}: line {line_no}: row {n_rows} has {values.size} entries, "
                                f"row 0 has {n_cols}"
                            )
                        nz = np.flatnonzero(values)
                        rows_i.append(np.full(nz.size, n_rows))
                        rows_j.append(nz)
                        rows_v.append(values[nz])
                        n_rows += 1
                    elif depth == 1:
                        closed = True
                    else:
                        raise InputError(f"{path}: line {line_no}: unbalanced ']'")
                    depth -= 1
                else:
                    if depth != 2:
                        raise InputError(f"{path}: line {line_no}: number '{tok}' outside a bracketed row")
                    row_tokens.append(tok)
    if not closed:
        raise InputError(f"{path}: not a SOFA matrix dump (expected '[' rows ... ']'; truncated file?)")
    n_cols = n_cols or 0
    if n_rows == 0:
        return sp.csr_matrix((0, 0))
    return sp.csr_matrix(
        (np.concatenate(rows_v), (np.concatenate(rows_i), np.concatenate(rows_j))), shape=(n_rows, n_cols)
    )


def _read_sofa_csv(path: Path) -> sp.csr_matrix:
    """Read SOFA's comma-separated dense dump."""
    rows_i, rows_j, rows_v = [], [], []
    n_rows, n_cols = 0, None
    with _open_text(path) as f:
        for line_no, line in enumerate(f, start=1):
            line = line.strip()
            if not line:
                continue
            try:
                values = np.array(line.split(","), dtype=float)
            except ValueError as exc:
                raise InputError(f"{path}: line {line_no}: {exc}") from exc
            if n_cols is None:
                n_cols = values.size
            elif values.size != n_cols:
                raise InputError(f"{path}: line {line_no} has {values.size} entries, line 1 has {n_cols}")
            nz = np.flatnonzero(values)
            rows_i.append(np.full(nz.size, n_rows))
            rows_j.append(nz)
            rows_v.append(values[nz])
            n_rows += 1
    if n_rows == 0:
        raise InputError(f"{path}: empty CSV matrix")
    return sp.csr_matrix(
        (np.concatenate(rows_v), (np.concatenate(rows_i), np.concatenate(rows_j))), shape=(n_rows, n_cols)
    )


def read_matrix(path: str | Path, default_format: str | None = None) -> sp.csr_matrix | np.ndarray:
    """Read one matrix file.

    Parameters
    ----------
    path : str or Path
        ``.mtx`` / ``.mm`` (Matrix Market), ``.txt`` (SOFA dump), ``.csv`` (SOFA CSV), each
        optionally gzipped (``.gz``).
    default_format : {"matrix-market", "sofa"}, optional
        How to read a file with another extension (``"sofa"``: the bracketed text dump).

    Returns
    -------
    csr_matrix, or (k, 1) ndarray for a dense Matrix Market column

    Raises
    ------
    InputError
        Missing, unreadable or malformed file, non-finite entries (the message names the
        file).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: matrix file not found")
    suffixes = [s.lower() for s in path.suffixes]
    kind = suffixes[-2] if suffixes and suffixes[-1] == ".gz" and len(suffixes) > 1 else (suffixes[-1] if suffixes else "")
    try:
        if kind in (".mtx", ".mm"):
            A = scipy.io.mmread(str(path))
        elif kind == ".csv":
            A = _read_sofa_csv(path)
        elif kind == ".txt" or default_format == "sofa":
            A = _read_sofa_txt(path)
        elif default_format == "matrix-market":
            A = scipy.io.mmread(str(path))
        else:
            raise InputError(f"{path}: unknown matrix format '{kind}'; use .mtx, .mm, .txt (SOFA) or .csv (SOFA)")
    except InputError:
        raise
    except Exception as exc:  # scipy's Matrix Market parser raises ValueError and friends
        raise InputError(f"{path}: cannot read matrix: {exc}") from exc
    if sp.issparse(A):
        A = sp.csr_matrix(A, dtype=float)
        data = A.data
    else:
        A = np.atleast_2d(np.asarray(A))
        if np.iscomplexobj(A):
            raise InputError(f"{path}: complex matrix; a real matrix is needed")
        A = A.astype(float)
        data = A
    if not np.all(np.isfinite(data)):
        raise InputError(f"{path}: matrix has non-finite entries")
    if not sp.issparse(A) and not (A.ndim == 2 and A.shape[1] == 1 and A.shape[0] > 1):
        A = sp.csr_matrix(A)
    return A


def _check_square_symmetric(
    A: sp.csr_matrix, path: str, what: str, allow_zero: bool = False
) -> sp.csr_matrix:
    if A.shape[0] != A.shape[1]:
        raise InputError(f"{path}: {what} must be square, got {A.shape[0]} x {A.shape[1]}")
    scale = abs(A).max() if A.nnz else 0.0
    if scale == 0:
        if allow_zero:
            return sp.csr_matrix(A.shape)
        raise InputError(f"{path}: {what} is zero")
    asym = abs(A - A.T).max() if A.nnz else 0.0
    if asym > SYMMETRY_RTOL * scale:
        raise InputError(
            f"{path}: {what} is not symmetric (max |A - A^T| / max |A| = {asym / scale:.2e} > {SYMMETRY_RTOL:g})"
        )
    S = ((A + A.T) * 0.5).tocsr()
    S.sort_indices()
    return S


def _cholesky_backend() -> str | None:
    """The sparse Cholesky ``factorize`` uses for SPD matrices, or None (SuperLU only)."""
    backend = resolve_backend("auto", spd=True)
    return None if backend == "splu" else backend


def _check_positive_definite(M: sp.csr_matrix, path: str, what: str) -> None:
    diag = M.diagonal()
    if np.any(diag <= 0):
        i = int(np.flatnonzero(diag <= 0)[0])
        raise InputError(f"{path}: {what} is not positive definite (diagonal entry {i} is {diag[i]:.3e})")
    offdiag = M - sp.diags(diag)
    if offdiag.nnz == 0 or abs(offdiag).max() == 0:
        return
    n = M.shape[0]
    backend = _cholesky_backend()
    if backend is not None:
        try:
            factorize(sp.csc_matrix(M), spd=True, backend=backend)
        except NumericalError as exc:
            raise InputError(f"{path}: {what} is not positive definite ({exc})") from exc
        return
    if n <= DENSE_CHECK_MAX:
        try:
            np.linalg.cholesky(M.toarray())
            return
        except np.linalg.LinAlgError as exc:
            raise InputError(f"{path}: {what} is not positive definite") from exc
    lam = spla.eigsh(M, k=1, which="SA", tol=1e-6, return_eigenvectors=False)[0]
    if lam <= 0:
        raise InputError(f"{path}: {what} is not positive definite (smallest eigenvalue {lam:.3e})")


def _as_square(A, path: str, what: str, allow_zero: bool = False) -> sp.csr_matrix:
    if not sp.issparse(A):  # a dense column: the diagonal of a lumped matrix
        A = sp.diags(np.asarray(A).ravel()).tocsr()
    return _check_square_symmetric(A, path, what, allow_zero)


def projected_dofs(S: sp.spmatrix) -> np.ndarray:
    """DOFs whose row and column of ``S`` are unit vectors (SOFA's projective constraints).

    Parameters
    ----------
    S : (N, N) sparse

    Returns
    -------
    (k,) int64
        Sorted indices ``i`` with ``S[i, :] = S[:, i]ᵀ = e_iᵀ``.
    """
    A = sp.csr_matrix(S)
    A.eliminate_zeros()
    diag = A.diagonal()
    row_nnz = np.diff(A.indptr)
    col_nnz = np.diff(A.tocsc().indptr)
    return np.flatnonzero((row_nnz == 1) & (col_nnz == 1) & (diag == 1.0)).astype(np.int64)


def _clean(A: sp.spmatrix) -> sp.csr_matrix:
    A = sp.csr_matrix(A)
    if A.nnz:
        A.data[abs(A.data) <= DROP_RTOL * abs(A.data).max()] = 0.0
        A.eliminate_zeros()
    A.sort_indices()
    return A


def _restrict_columns(A: sp.csr_matrix, n_full: int, free: np.ndarray, path: str, what: str, rows_are: str) -> sp.csr_matrix:
    n_free = free.size
    if A.shape[1] == n_full:
        return A[:, free].tocsr()
    if A.shape[1] == n_free:
        return A
    hint = ""
    if A.shape[0] in (n_full, n_free):
        hint = " (it looks transposed: write it with one row per " + rows_are + ")"
    raise InputError(
        f"{path}: {what} must have {n_full} columns (all DOFs) or {n_free} (free DOFs), "
        f"got {A.shape[0]} x {A.shape[1]}{hint}"
    )


def _names(given: Sequence[str] | None, count: int, prefix: str, what: str) -> tuple[str, ...]:
    if given is None:
        return tuple(f"{prefix}{i + 1}" for i in range(count))
    given = tuple(given)
    if len(given) != count:
        raise InputError(f"{what}: {len(given)} names for {count} rows")
    if len(set(given)) != count:
        raise InputError(f"{what}: duplicate names")
    return given


def _output_rows(C: sp.csr_matrix, names: tuple[str, ...], H: sp.csr_matrix, cable_names: tuple[str, ...]) -> OutputRows:
    """Base rows: the outputs file's rows, then the cable rows whose names the file lacks."""
    extra = [i for i, c in enumerate(cable_names) if c not in names]
    matrix = sp.vstack([C, H[extra]]).tocsr() if extra else C
    all_names = names + tuple(cable_names[i] for i in extra)
    groups = {n.rsplit(".", 1)[0] for n in all_names if "." in n}
    markers = tuple(
        g for g in sorted(groups) if all(f"{g}.{a}" in all_names for a in AXES) and g not in all_names
    )
    return OutputRows(matrix, all_names, markers)


def load_model(
    *,
    cables: str | Path,
    outputs: str | Path,
    measured: Sequence[str | OutputCombination],
    tracked: Sequence[str | OutputCombination],
    tension_max: float | Sequence[float],
    mass: str | Path | None = None,
    stiffness: str | Path | None = None,
    damping: str | Path | None = None,
    system: Sequence[SystemDump] = (),
    rayleigh_mass: float | None = None,
    rayleigh_stiffness: float | None = None,
    damping_ratio: float | None = None,
    damping_modes: tuple[int, int] = (1, 3),
    damping_frequencies: tuple[float, float] | None = None,
    output_names: Sequence[str] | None = None,
    cable_names: Sequence[str] | None = None,
    fixed_dofs: Sequence[int] | None = None,
    pretension: float | Sequence[float] = 0.0,
    tension_min: float | Sequence[float] = 0.0,
    file_format: str | None = None,
    progress: Progress | None = None,
) -> MechanicalModel:
    """Build a :class:`MechanicalModel` from matrix files (see the module docstring).

    Parameters
    ----------
    cables : path
        ``H``, ``m × N`` (or ``m × n`` on the free DOFs), dimensionless.
    outputs : path
        Output rows, ``p × N`` (or ``× n``): marker displacements, sensor readings...
    measured, tracked : sequence of str or OutputCombination
        Output specs over the named rows, as for a mesh (:func:`.outputs.build_output_matrix`):
        names of the outputs file's rows, cable names (their ``H`` rows, unless the outputs
        file has a row of that name), a marker group ``"tip"`` when rows ``tip.x/.y/.z``
        exist, and combinations ``"saddle = cable1 - cable2 + cable3 - cable4"``.
    tension_max : float or (m,) float, N
    mass, stiffness, damping : path, optional
        ``M`` (kg), ``K`` (N/m), ``D`` (N s/m), ``N × N``.
    system : sequence of SystemDump
        Zero, one or two dumps of ``S = M + h D + h² K``.
    rayleigh_mass : float, 1/s, optional
    rayleigh_stiffness : float, s, optional
        Both or neither.
    damping_ratio : float, optional
        Instead of the coefficients when ``M`` and ``K`` are files: ``ζ`` at two modes
        (``damping_modes``, 1-based) or two frequencies (``damping_frequencies``, Hz).
    damping_modes : (int, int)
    damping_frequencies : (float, float), Hz, optional
    output_names : sequence of str, optional
        One per row of the outputs file; default ``y1, y2, ...``.
    cable_names : sequence of str, optional
        Default ``cable1, cable2, ...``.
    fixed_dofs : sequence of int, optional
        DOFs (files' numbering) to eliminate. Default: the unit rows of the first ``S`` dump,
        or none.
    pretension, tension_min : float or (m,) float, N
    file_format : {"matrix-market", "sofa"}, optional
        How to read files whose extension is not one of ``.mtx .mm .txt .csv``.
    progress : callable, optional

    Returns
    -------
    MechanicalModel
        ``free_dofs = arange(n)``, ``n_nodes = n // 3`` (the files carry no mesh).

    Raises
    ------
    InputError
        A missing or malformed file, wrong shapes, a non-symmetric ``M``/``K``/``D``/``S``,
        ``M`` not positive definite, or a combination of inputs from which ``M`` and ``K``
        cannot be separated (the message lists the accepted ones).
    UnknownOutputError, OutputSpecError
        From the output specs (they are InputErrors too).
    ValueError
        For inconsistent tensions.
    """
    def step(msg: str, frac: float) -> None:
        if progress is not None:
            progress(msg, frac)

    def read(path) -> sp.csr_matrix | np.ndarray:
        return read_matrix(path, default_format=file_format)

    if (rayleigh_mass is None) != (rayleigh_stiffness is None):
        raise InputError("give both Rayleigh coefficients (rayleigh_mass, rayleigh_stiffness) or neither")
    have_rayleigh = rayleigh_mass is not None
    if have_rayleigh and damping_ratio is not None:
        raise InputError("give the Rayleigh coefficients or a damping ratio, not both")
    a_m = float(rayleigh_mass) if have_rayleigh else np.nan
    a_k = float(rayleigh_stiffness) if have_rayleigh else np.nan
    if have_rayleigh and (a_m < 0 or a_k < 0):
        raise InputError(f"Rayleigh coefficients must be >= 0, got a_M={a_m}, a_K={a_k}")
    system = tuple(system)
    if len(system) > 2:
        raise InputError(f"at most two system dumps can be used, got {len(system)}")
    for d in system:
        if d.h is None or not d.h > 0:
            raise InputError(f"{d.path}: the time step h of the system dump must be > 0 s, got {d.h}")

    step("reading matrices", 0.0)
    M = _as_square(read(mass), str(mass), "M") if mass is not None else None
    K = _as_square(read(stiffness), str(stiffness), "K") if stiffness is not None else None
    D = _as_square(read(damping), str(damping), "D", allow_zero=True) if damping is not None else None
    S = [(_as_square(read(d.path), str(d.path), "S"), d) for d in system]

    sizes = {str(p): A.shape[0] for p, A in [(mass, M), (stiffness, K), (damping, D)] if A is not None}
    sizes.update({str(d.path): A.shape[0] for A, d in S})
    if not sizes:
        raise InputError("no model matrices given: need mass and stiffness files, or system dumps")
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{p}: {n}" for p, n in sizes.items())
        raise InputError(f"model matrices have different sizes ({listing})")
    n_full = next(iter(sizes.values()))

    accepted = (
        "accepted: (1) mass + stiffness + (damping file, Rayleigh coefficients or damping ratio); "
        "(2) one system dump + mass + Rayleigh; (3) one system dump + stiffness + Rayleigh; "
        "(4) two system dumps at different h + Rayleigh; (5) one system dump + mass + stiffness"
    )
    given = [name for name, v in [("mass", M), ("stiffness", K), ("damping", D)] if v is not None]
    given.append(f"{len(S)} system dump(s)")
    if have_rayleigh:
        given.append("Rayleigh coefficients")
    if damping_ratio is not None:
        given.append("damping ratio")
    given_txt = ", ".join(given)
    ratio_wanted = damping_ratio is not None

    if D is not None and (S or have_rayleigh or ratio_wanted):
        raise InputError(f"a damping file excludes system dumps and other damping inputs (given: {given_txt})")
    if ratio_wanted and S:
        raise InputError(
            f"with a system dump, damping is part of S: give the Rayleigh coefficients it was written with "
            f"(given: {given_txt}); {accepted}"
        )
    if not S:
        if M is None or K is None:
            raise InputError(f"M and K cannot both be determined (given: {given_txt}); {accepted}")
        if D is None and not have_rayleigh and not ratio_wanted:
            raise InputError(f"damping is missing (given: {given_txt}); {accepted}")
    elif len(S) == 1:
        S1, d1 = S[0]
        h = d1.h
        if M is not None and K is not None:
            if have_rayleigh:
                raise InputError(f"system dump + mass + stiffness determine D: drop the Rayleigh coefficients (given: {given_txt})")
            D = _clean((S1 - M - h * h * K) / h)
        elif not have_rayleigh:
            raise InputError(f"one system dump needs the Rayleigh coefficients with mass or stiffness (given: {given_txt}); {accepted}")
        elif M is not None:
            K = _clean((S1 - (1 + h * a_m) * M) / (h * a_k + h * h))
        elif K is not None:
            M = _clean((S1 - (h * a_k + h * h) * K) / (1 + h * a_m))
        else:
            raise InputError(f"M and K cannot be separated from one system dump S = M + hD + h^2 K (given: {given_txt}); {accepted}")
    else:
        if M is not None or K is not None or not have_rayleigh:
            raise InputError(f"two system dumps need the Rayleigh coefficients and no mass/stiffness file (given: {given_txt}); {accepted}")
        (S1, d1), (S2, d2) = S
        al1, al2 = 1 + d1.h * a_m, 1 + d2.h * a_m
        be1, be2 = d1.h * a_k + d1.h**2, d2.h * a_k + d2.h**2
        det = al1 * be2 - al2 * be1
        if abs(det) <= 1e-12 * max(abs(al1 * be2), abs(al2 * be1)):
            raise InputError(f"{d1.path}, {d2.path}: the two system dumps need different time steps h (got {d1.h}, {d2.h})")
        M = _clean((be2 * S1 - be1 * S2) / det)
        K = _clean((al1 * S2 - al2 * S1) / det)

    step("checking matrices", 0.4)
    if fixed_dofs is not None:
        fixed = np.unique(np.asarray(fixed_dofs, dtype=np.int64))
        if fixed.size and (fixed[0] < 0 or fixed[-1] >= n_full):
            raise InputError(f"fixed_dofs must be in [0, {n_full}), got {fixed[0]}..{fixed[-1]}")
    elif S:
        fixed = projected_dofs(S[0][0])
    else:
        fixed = np.zeros(0, dtype=np.int64)
    free = np.setdiff1d(np.arange(n_full), fixed)
    if free.size == 0:
        raise InputError("every DOF is fixed")
    M = _clean(M[free][:, free])
    K = _clean(K[free][:, free])
    mass_src = str(mass) if mass is not None else " + ".join(str(d.path) for _, d in S)
    stiff_src = str(stiffness) if stiffness is not None else " + ".join(str(d.path) for _, d in S)
    M = _check_square_symmetric(M, mass_src, "M")
    K = _check_square_symmetric(K, stiff_src, "K")
    _check_positive_definite(M, mass_src, "M")
    if np.any(K.diagonal() < 0):
        raise InputError(f"{stiff_src}: K has negative diagonal entries; it is not a stiffness matrix")
    if ratio_wanted:
        from .mass import rayleigh_coefficients
        from .modal import rayleigh_for_modes

        step("damping from the natural frequencies", 0.5)
        if damping_frequencies is not None:
            a_m, a_k = rayleigh_coefficients(damping_ratio, *damping_frequencies)
        else:
            a_m, a_k, _ = rayleigh_for_modes(K, M, damping_ratio, tuple(damping_modes))
    if D is None:
        D = (a_m * M + a_k * K).tocsr()
    else:
        damp_src = str(damping) if damping is not None else str(S[0][1].path)
        D = _check_square_symmetric(_clean(D[free][:, free]), damp_src, "D", allow_zero=True)
    D.sort_indices()

    step("cables and outputs", 0.8)
    H = read(cables)
    H = sp.csr_matrix(H) if not sp.issparse(H) else H
    H = _restrict_columns(H, n_full, free, str(cables), "H", "cable")
    m = H.shape[0]
    c_names = _names(cable_names, m, "cable", f"{cables}")
    C = read(outputs)
    C = sp.csr_matrix(C) if not sp.issparse(C) else C
    C = _restrict_columns(C, n_full, free, str(outputs), "the outputs matrix", "output")
    o_names = _names(output_names, C.shape[0], "y", f"{outputs}")
    rows = _output_rows(C, o_names, H, c_names)
    C_m, measured_names = build_output_matrix(measured, rows, context="measured")
    C_t, tracked_names = build_output_matrix(tracked, rows, context="tracked")

    lam0, lo, hi = cable_tensions(pretension, tension_min, tension_max, c_names)
    n = free.size
    step("model loaded", 1.0)
    return MechanicalModel(
        M=M,
        K=K,
        D=D,
        H=H.tocsr(),
        C_m=C_m,
        C_t=C_t,
        measured_names=measured_names,
        tracked_names=tracked_names,
        cable_names=c_names,
        free_dofs=np.arange(n, dtype=np.int64),
        n_nodes=n // 3,
        pretension=lam0,
        tension_min=lo,
        tension_max=hi,
        rayleigh_mass=float(a_m),
        rayleigh_stiffness=float(a_k),
    )


def read_model_files(
    *,
    format: str = "matrix-market",
    mass: str | Path | None,
    stiffness: str | Path | None,
    cables: str | Path,
    outputs: str | Path,
    measured: Sequence[str | OutputCombination],
    tracked: Sequence[str | OutputCombination],
    tension_max: float | Sequence[float],
    damping: str | Path | None = None,
    system_matrix: str | Path | None = None,
    h: float | None = None,
    rayleigh_mass: float | None = None,
    rayleigh_stiffness: float | None = None,
    output_names: Sequence[str] | None = None,
    cable_names: Sequence[str] | None = None,
    pretension: float | Sequence[float] = 0.0,
    tension_min: float | Sequence[float] = 0.0,
    **more,
) -> MechanicalModel:
    """The CLI's entry point: :func:`load_model` with one optional system dump at step ``h``.

    Parameters
    ----------
    format : {"matrix-market", "sofa"}
        How files with an unrecognised extension are read.
    mass, stiffness, damping, cables, outputs : path
    system_matrix : path, optional
        A dump of ``S = M + h D + h² K`` written at step ``h`` (s).
    h : float, s
        The dump's step (required with ``system_matrix``).
    measured, tracked, rayleigh_mass, rayleigh_stiffness, output_names, cable_names,
    pretension, tension_min, tension_max
        As for :func:`load_model`.
    **more
        Further keywords of :func:`load_model` (``damping_ratio``, ``damping_modes``,
        ``damping_frequencies``, ``fixed_dofs``, ``progress``).

    Returns
    -------
    MechanicalModel
    """
    if format not in ("matrix-market", "sofa"):
        raise ValueError(f"format must be 'matrix-market' or 'sofa', got {format!r}")
    system = [SystemDump(system_matrix, h)] if system_matrix is not None else []
    return load_model(
        mass=mass, stiffness=stiffness, damping=damping, system=system, cables=cables,
        outputs=outputs, measured=measured, tracked=tracked, rayleigh_mass=rayleigh_mass,
        rayleigh_stiffness=rayleigh_stiffness, output_names=output_names, cable_names=cable_names,
        pretension=pretension, tension_min=tension_min, tension_max=tension_max,
        file_format=format, **more,
    )


def write_model(model: MechanicalModel, directory: str | Path) -> tuple[dict[str, Path], tuple[str, ...]]:
    """Write a model as Matrix Market files (the inverse of :func:`load_model`).

    Parameters
    ----------
    model : MechanicalModel
    directory : str or Path
        Created if missing.

    Returns
    -------
    paths : dict of str -> Path
        ``"mass"``, ``"stiffness"``, ``"damping"``, ``"cables"``, ``"outputs"`` -> file.
    output_names : tuple of str
        Names of the rows of the outputs file: the measured rows, then the tracked rows not
        measured; ``load_model(..., measured=model.measured_names,
        tracked=model.tracked_names, output_names=output_names)`` gives the model back.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    keep_t = [i for i, n in enumerate(model.tracked_names) if n not in model.measured_names]
    outputs = sp.vstack([model.C_m, model.C_t[keep_t]]).tocsr() if keep_t else model.C_m
    names = tuple(model.measured_names) + tuple(model.tracked_names[i] for i in keep_t)
    paths = {}
    for key, A in [("mass", model.M), ("stiffness", model.K), ("damping", model.D), ("cables", model.H),
                   ("outputs", outputs)]:
        p = directory / f"{key}.mtx"
        scipy.io.mmwrite(str(p), sp.coo_matrix(A), precision=17)
        paths[key] = p
    return paths, names
