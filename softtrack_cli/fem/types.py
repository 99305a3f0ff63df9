"""Domain objects of stage ``assemble`` (method.md §2), and the column stacks their users
pass: ``k`` states or loads side by side, a ``(rows,)`` vector being one column."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import InputError


class TensionLimits:
    """What follows from per-cable tensions ``pretension``, ``tension_min``, ``tension_max``
    ((m,) float arrays, N, set by the class that uses this): the input range of ``u = λ − λ0``.

    Shared by the workspace sampling (``bound.sampling.TensionBox``) and the simulated
    actuators (``simulate.closed_loop.ActuatorLimits``), which validate their tensions each
    in their own terms.
    """

    @property
    def m(self) -> int:
        """Number of cables."""
        return self.pretension.size

    @property
    def u_min(self) -> np.ndarray:
        """Lowest input ``λ_min − λ0`` (≤ 0), (m,) N."""
        return self.tension_min - self.pretension

    @property
    def u_max(self) -> np.ndarray:
        """Highest input ``λ_max − λ0`` (≥ 0), (m,) N."""
        return self.tension_max - self.pretension


@dataclass(frozen=True)
class MechanicalModel:
    """The linearised second-order model ``M q'' + D q' + K q = Hᵀ u`` on the free DOFs.

    ``n`` is the number of free degrees of freedom (3 per free node); the discrete state
    ``x = (v, q)`` of method.md (48) then has ``2n`` entries.

    Attributes
    ----------
    M : (n, n) sparse csr, kg
        Mass (consistent or lumped), symmetric positive definite.
    K : (n, n) sparse csr, N/m
        Stiffness, symmetric positive definite once fixed DOFs are eliminated.
    D : (n, n) sparse csr, N s/m
        Rayleigh damping ``a_M M + a_K K`` (at an equilibrium other than rest,
        ``a_M M + a_K K_R(u0)``: method.md §10).
    H : (m, n) sparse csr, dimensionless
        Cable matrix: row i is the derivative of the shortening of cable i; ``Hᵀ λ`` are
        the nodal forces of tensions ``λ`` (N).
    C_m : (p_m, n) sparse csr
        Measured outputs as functions of ``q`` (m for marker rows, m for cable rows).
    C_t : (p_t, n) sparse csr
        Tracked outputs as functions of ``q``.
    measured_names, tracked_names : tuple of str
        One name per row of ``C_m`` / ``C_t`` (``"tip.x"``, ``"cable1"``, ``"saddle"``, ...).
    cable_names : tuple of str
        One per row of ``H``.
    free_dofs : (n,) int64
        Indices into the global DOF vector ``3 * node + axis`` of the free DOFs.
    n_nodes : int
        Number of mesh nodes (free and fixed).
    pretension, tension_min, tension_max : (m,) float, N
        ``λ0``, ``λ_min``, ``λ_max``; the input is ``u = λ - λ0``.
    rayleigh_mass : float, 1/s
        ``a_M``.
    rayleigh_stiffness : float, s
        ``a_K``.
    equilibrium : (n,) float or None, m
        The displacements from rest ``u0`` of the state the model is linearised at
        (method.md (50)): the equilibrium under the pretension and gravity when ``assemble``
        linearises there (method.md §10), None for the rest shape.
    """

    M: sp.csr_matrix
    K: sp.csr_matrix
    D: sp.csr_matrix
    H: sp.csr_matrix
    C_m: sp.csr_matrix
    C_t: sp.csr_matrix
    measured_names: tuple[str, ...]
    tracked_names: tuple[str, ...]
    cable_names: tuple[str, ...]
    free_dofs: np.ndarray
    n_nodes: int
    pretension: np.ndarray
    tension_min: np.ndarray
    tension_max: np.ndarray
    rayleigh_mass: float
    rayleigh_stiffness: float
    equilibrium: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of free DOFs (the discrete model has ``2n`` states)."""
        return self.M.shape[0]

    @property
    def m(self) -> int:
        """Number of cables (inputs)."""
        return self.H.shape[0]


def as_columns(X: np.ndarray, rows: int, name: str) -> np.ndarray:
    """``X`` as ``(rows, k)`` columns (a ``(rows,)`` vector is one column).

    Raises
    ------
    InputError
        Another shape.
    """
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim != 2 or X.shape[0] != rows:
        raise InputError(f"{name} must have shape ({rows},) or ({rows}, k), got {np.shape(X)}")
    return X
