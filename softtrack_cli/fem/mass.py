"""Mass ``M`` and Rayleigh damping ``D = a_M M + a_K K`` (method.md §2).

Consistent P1 mass of a tetrahedron of volume ``V`` and density ``ρ``:
``M_ab = ρ V (1 + δ_ab) / 20 · I₃``. The lumped mass is its row sum, ``ρ V / 4 · I₃`` per
node and element, a diagonal matrix. Both carry the total mass ``ρ · volume`` in each
direction: ``1ᵀ M_x 1 = ρ V`` for the x-DOFs, and likewise y, z.

A total mass (SOFA's ``UniformMass totalMass``) is taken as a density,
``ρ = totalMass / volume`` (:func:`density_for_total_mass`). ``UniformMass`` itself puts
``totalMass / N`` on each of the ``N`` nodes, whatever their share of the volume: that is
not a finite-element mass (a finely meshed region gets more mass than its volume holds).
softtrack keeps its consistent (or lumped) FEM mass with that density, so the body's mass,
hence its weight and its inertia in translation, is SOFA's; the distribution follows the
volume, which moves the natural frequencies by a few percent against SOFA's on a graded
mesh.

SOFA's ``EulerImplicitSolver`` damps with ``rayleighMass`` and ``rayleighStiffness`` as
``D = rayleighMass · M + rayleighStiffness · K`` (its system matrix is
``(1 + h r_M) M + h (h + r_K) K``, i.e. ``M + h D + h² K``, with ``K`` the positive
stiffness): they are ``a_M`` and ``a_K`` here, unchanged.

The Rayleigh damping ratio of a mode of angular frequency ``ω`` is
``ζ(ω) = a_M / (2 ω) + a_K ω / 2``; :func:`rayleigh_coefficients` inverts it at two
frequencies (the CLI offers "ζ = 7 % on the first bending modes" through it).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp

from .elasticity import BlockPattern, assemble_blocks, block_pattern, shape_gradients

Progress = Callable[[str, float], None]

#: Consistent P1 mass pattern: ``(1 + δ_ab) / 20``, local pair (a, b) at index 4 a + b.
_CONSISTENT = ((np.ones((4, 4)) + np.eye(4)) / 20.0).ravel()


def assemble_mass(
    nodes: np.ndarray,
    tets: np.ndarray,
    density: float | np.ndarray,
    *,
    lumped: bool = False,
    pattern: BlockPattern | None = None,
    gradients: tuple[np.ndarray, np.ndarray] | None = None,
    progress: Progress | None = None,
) -> sp.csr_matrix:
    """Assemble the unconstrained mass matrix.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    density : float or (E,) float, kg/m³
        ``ρ > 0``.
    lumped : bool
        Row-sum lumping (diagonal ``M``) instead of the consistent mass.
    pattern : BlockPattern, optional
        Reused for the consistent mass (the lumped one is diagonal).
    gradients : (grads, volumes), optional
        Reuse :func:`shape_gradients` (only the volumes are used).
    progress : callable, optional

    Returns
    -------
    M : (3N, 3N) csr_matrix, kg
        Symmetric positive definite (on the nodes that belong to an element).
    """
    rho = np.broadcast_to(np.asarray(density, dtype=float), (len(tets),))
    if np.any(~(rho > 0)):
        raise ValueError("density must be > 0 kg/m^3 everywhere")
    volumes = gradients[1] if gradients is not None else shape_gradients(nodes, tets)[1]
    element_mass = rho * volumes  # kg
    n_nodes = len(nodes)
    if lumped:
        node_mass = np.bincount(
            np.asarray(tets).ravel(), weights=np.repeat(element_mass / 4.0, 4), minlength=n_nodes
        )
        if progress is not None:
            progress("assembling lumped mass", 1.0)
        return sp.diags(np.repeat(node_mass, 3)).tocsr()
    if pattern is None:
        pattern = block_pattern(tets, n_nodes)
    eye = np.eye(3)

    def blocks(chunk: slice) -> np.ndarray:
        m = element_mass[chunk][:, None] * _CONSISTENT[None, :]  # (c, 16)
        return m[:, :, None, None] * eye

    return assemble_blocks(pattern, blocks, len(tets), progress=progress, label="assembling mass")


def density_for_total_mass(nodes: np.ndarray, tets: np.ndarray, total_mass: float) -> float:
    """The uniform density that gives a body its total mass.

    Parameters
    ----------
    nodes : (N, 3) float, m
    tets : (E, 4) int
    total_mass : float, kg
        ``> 0`` (SOFA ``UniformMass totalMass``).

    Returns
    -------
    float, kg/m³
        ``total_mass / volume``; with it ``1ᵀ M_x 1 = total_mass`` for either mass matrix.
    """
    if not total_mass > 0:
        raise ValueError(f"total mass must be > 0 kg, got {total_mass}")
    volume = float(shape_gradients(nodes, tets)[1].sum())
    return float(total_mass) / volume


def rayleigh_damping(
    mass: sp.spmatrix, stiffness: sp.spmatrix, rayleigh_mass: float, rayleigh_stiffness: float
) -> sp.csr_matrix:
    """Rayleigh damping ``D = a_M M + a_K K`` (method.md §2).

    Parameters
    ----------
    mass : (n, n) sparse, kg
    stiffness : (n, n) sparse, N/m
    rayleigh_mass : float, 1/s
        ``a_M >= 0``.
    rayleigh_stiffness : float, s
        ``a_K >= 0``.

    Returns
    -------
    D : (n, n) csr_matrix, N s/m
    """
    if rayleigh_mass < 0 or rayleigh_stiffness < 0:
        raise ValueError(
            f"Rayleigh coefficients must be >= 0, got a_M={rayleigh_mass}, a_K={rayleigh_stiffness}"
        )
    D = (rayleigh_mass * sp.csr_matrix(mass) + rayleigh_stiffness * sp.csr_matrix(stiffness)).tocsr()
    D.sort_indices()
    return D


def rayleigh_coefficients(
    damping_ratio: float | tuple[float, float], frequency_1: float, frequency_2: float
) -> tuple[float, float]:
    """Rayleigh coefficients that give a damping ratio at two frequencies.

    Solves ``ζ_k = a_M / (2 ω_k) + a_K ω_k / 2`` at ``ω_k = 2π f_k``, k = 1, 2. For one
    ``ζ`` at both: ``a_M = 2 ζ ω₁ ω₂ / (ω₁ + ω₂)``, ``a_K = 2 ζ / (ω₁ + ω₂)``; between the
    two frequencies the ratio is below ``ζ``, outside above.

    Parameters
    ----------
    damping_ratio : float or (float, float)
        ``ζ`` (e.g. 0.07), or ``(ζ₁, ζ₂)``.
    frequency_1, frequency_2 : float, Hz
        Two distinct positive frequencies (e.g. the first and second bending modes).

    Returns
    -------
    a_M : float, 1/s
    a_K : float, s

    Raises
    ------
    ValueError
        For non-positive or equal frequencies, or if the two ratios ask for a negative
        coefficient (Rayleigh damping cannot fall faster than ``1/ω`` nor rise faster
        than ``ω``).
    """
    z1, z2 = (damping_ratio, damping_ratio) if np.isscalar(damping_ratio) else damping_ratio
    if not (frequency_1 > 0 and frequency_2 > 0) or frequency_1 == frequency_2:
        raise ValueError(
            f"need two distinct positive frequencies, got {frequency_1} Hz and {frequency_2} Hz"
        )
    if z1 < 0 or z2 < 0:
        raise ValueError(f"damping ratios must be >= 0, got {(z1, z2)}")
    w1, w2 = 2 * np.pi * frequency_1, 2 * np.pi * frequency_2
    A = np.array([[1 / (2 * w1), w1 / 2], [1 / (2 * w2), w2 / 2]])
    a_m, a_k = np.linalg.solve(A, np.array([z1, z2]))
    if a_m < 0 or a_k < 0:
        raise ValueError(
            f"damping ratios {(z1, z2)} at {frequency_1} Hz and {frequency_2} Hz need a negative "
            f"Rayleigh coefficient (a_M={a_m:.3g}, a_K={a_k:.3g})"
        )
    return float(a_m), float(a_k)


def rayleigh_damping_ratio(
    frequency_hz: np.ndarray | float, rayleigh_mass: float, rayleigh_stiffness: float
) -> np.ndarray:
    """Damping ratio of Rayleigh damping at given frequencies.

    Parameters
    ----------
    frequency_hz : float or (k,) float, Hz
        Positive.
    rayleigh_mass : float, 1/s
    rayleigh_stiffness : float, s

    Returns
    -------
    (k,) float
        ``ζ = a_M / (2 ω) + a_K ω / 2``, ``ω = 2π f``.
    """
    w = 2 * np.pi * np.asarray(frequency_hz, dtype=float)
    return rayleigh_mass / (2 * w) + rayleigh_stiffness * w / 2
