"""The exact zero-order-hold sampled plant of a Rayleigh-damped FEM model, mode by mode.

With Rayleigh damping ``D = a_M M + a_K K`` the undamped modes ``K φ_i = ω_i² M φ_i``
(``ΦᵀMΦ = I``) diagonalise M, D and K together: each modal coordinate obeys ::

    η̈_i + c_i η̇_i + ω_i² η_i = φ_iᵀ B_in w,    c_i = a_M + a_K ω_i²,    q = Σ_i φ_i η_i,

with the input ``w`` (cable tensions about ``λ0`` and the push load's coordinates) held over
each period ``h``. Its exact sampled form is a 2×2 map per mode, ``[η; η̇]⁺ = Φ_i [η; η̇] +
Γ_i φ_iᵀB_in w`` (the exponential of a 3×3 matrix). A mode whose slowest root decays to
``|z| ≤ tol`` within one period is at its static deflection by the next sample, so the modes
above a cut-off are lumped into one quasi-static term: the next sample's displacement gains
``(K⁻¹ − Φ_k Ω_k⁻² Φ_kᵀ) B_inᵀ w_k`` (the static compliance of the modes not kept, from one
factorisation of ``K``), a one-period delay of the input. Nothing else is approximated: the
kept modes are exact, and the lumped ones are wrong only by their ``|z| ≤ tol`` transient
(measured on the trunk: 17 modes with ``tol = 1e-8`` give the closed loop's spectral radius to
1e-9 against all 4551 modes).

This is the plant on which a design is checked against *other* models of the same robot (a
refined mesh, another element, another material): a 30 000-DOF model costs one shift-invert
Lanczos run and one factorisation, after which its closed loop is a small dense matrix whose
spectral radius is exact, and each scenario a small dense recursion. It needs Rayleigh damping;
a model with a general damping matrix is refused (use the generalised-α plant,
:mod:`softtrack_cli.model.plant`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ..errors import InputError, NumericalError

#: A mode is lumped into the quasi-static term when its slowest root has ``|z| ≤`` this per
#: period: its transient is then below this fraction of its static deflection one sample
#: after the input changes.
MODAL_TOL = 1e-8
#: Modes computed per Lanczos round, doubled until the last one is fast enough to lump.
MODE_BATCH = 24
#: Most modes kept (a model this slow per period is refused rather than truncated).
MAX_MODES = 2000


def _slowest_root_modulus(omega2: np.ndarray, c: np.ndarray, h: float) -> np.ndarray:
    """``max |e^{λh}|`` over the two roots of ``λ² + c λ + ω² = 0`` (per mode)."""
    disc = c * c - 4.0 * omega2
    re = np.where(disc >= 0, (-c + np.sqrt(np.maximum(disc, 0.0))) / 2.0, -c / 2.0)
    return np.exp(re * h)


def _zoh_mode(omega2: float, c: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``Φ`` (2, 2) and ``Γ`` (2,) of ``[η; η̇]`` for a unit force held over ``h``."""
    Z = sla.expm(np.array([[0.0, 1.0, 0.0], [-omega2, -c, 1.0], [0.0, 0.0, 0.0]]) * h)
    return Z[:2, :2], Z[:2, 2]


@dataclass
class ModalPlant:
    """The exact ZOH sampled plant (module docstring), as a small dense system.

    State ``z = (η_1, η̇_1, …, η_k, η̇_k, w_{k−1})``; ``z⁺ = A z + B w``; ``y = C z``.

    Attributes
    ----------
    A : (n_z, n_z) float
    B : (n_z, n_in) float
        Inputs ``w = (u, c_F)``: the ``m`` cables, then the load coordinates.
    C_m, C_t : (p_m, n_z), (p_t, n_z) float
        Measured and tracked rows (on the displacements).
    h : float, s
    m : int
        Cables.
    n_force : int
    force_basis : (3, n_force) float
    frequencies_hz : (k,) float
        The kept modes.
    tol : float
        The lumping threshold used.
    kind : str
        ``"modal"``.
    """

    A: np.ndarray
    B: np.ndarray
    C_m: np.ndarray
    C_t: np.ndarray
    h: float
    m: int
    n_force: int
    force_basis: np.ndarray
    frequencies_hz: np.ndarray
    tol: float
    kind: str = "modal"

    @property
    def p_m(self) -> int:
        """Measured rows."""
        return self.C_m.shape[0]

    @property
    def p_t(self) -> int:
        """Tracked rows."""
        return self.C_t.shape[0]

    @property
    def n_modes(self) -> int:
        """Modes kept exactly."""
        return self.frequencies_hz.size

    @classmethod
    def from_mechanical(cls, mech, h: float, *, load=None, force_basis: np.ndarray | None = None,
                        tol: float = MODAL_TOL, backend: str = "auto") -> "ModalPlant":
        """Build it from a :class:`~softtrack_cli.fem.types.MechanicalModel`.

        Parameters
        ----------
        mech : MechanicalModel
            With Rayleigh coefficients (``rayleigh_mass``, ``rayleigh_stiffness``) and ``D``
            equal to ``a_M M + a_K K``.
        h : float, s
        load : (n, 3) sparse or None
            The push's load matrix (:func:`~softtrack_cli.model.loads.point_load`).
        force_basis : (3, q) float or None
            Orthonormal load directions (default: all three when a load is given).
        tol : float
            :data:`MODAL_TOL`.

        Raises
        ------
        InputError
            No Rayleigh damping (``D ≠ a_M M + a_K K``), or bad sizes.
        NumericalError
            More than :data:`MAX_MODES` modes are too slow to lump.
        """
        from ..fem.modal import natural_frequencies
        from ..linsolve import factorize

        if not (np.isfinite(h) and h > 0):
            raise InputError(f"h must be positive, got {h!r}")
        aM, aK = float(mech.rayleigh_mass), float(mech.rayleigh_stiffness)
        M, K, D = (sp.csr_matrix(x) for x in (mech.M, mech.K, mech.D))
        resid = D - (aM * M + aK * K)
        scale = max(abs(D).max(), np.finfo(float).tiny)
        if resid.nnz and abs(resid).max() > 1e-9 * scale:
            raise InputError("the modal plant needs Rayleigh damping D = a_M M + a_K K; this "
                             "model's D is not (use the generalised-α plant)")
        H = sp.csr_matrix(mech.H)
        if load is None:
            B_in = H.toarray().T                                     # (n, m)
            basis = np.zeros((3, 0))
        else:
            load = sp.csr_matrix(load)
            basis = np.eye(3) if force_basis is None else np.asarray(force_basis, float).reshape(3, -1)
            B_in = np.hstack([H.toarray().T, (load @ sp.csr_matrix(basis)).toarray()])
        n = M.shape[0]
        k = min(MODE_BATCH, n - 1)
        while True:
            res = natural_frequencies(K, M, k, rayleigh_mass=aM, rayleigh_stiffness=aK,
                                      return_modes=True, backend=backend)
            w2 = np.asarray(res.eigenvalues, float)
            zmax = _slowest_root_modulus(w2, aM + aK * w2, h)
            if zmax[-1] <= tol or k >= n - 1:
                break
            if k >= MAX_MODES:
                raise NumericalError(f"modal plant: {k} modes and the last still has |z| = "
                                     f"{zmax[-1]:.2e} > {tol:g} per period; use the generalised-α plant")
            k = min(2 * k, n - 1, MAX_MODES)
        keep = zmax > tol
        Phi = res.modes[:, keep]                                     # (n, k_kept)
        w2k = w2[keep]
        kk = int(keep.sum())
        n_in = B_in.shape[1]
        Bm = Phi.T @ B_in                                            # modal forces (k, n_in)
        A = np.zeros((2 * kk + n_in, 2 * kk + n_in))
        B = np.zeros((2 * kk + n_in, n_in))
        for i in range(kk):
            Ph, Ga = _zoh_mode(w2k[i], aM + aK * w2k[i], h)
            A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = Ph
            B[2 * i:2 * i + 2] = np.outer(Ga, Bm[i])
        B[2 * kk:] = np.eye(n_in)
        # quasi-static compliance of the modes not kept: (K⁻¹ − Φ Ω⁻² Φᵀ) B_in
        fac = factorize(K.tocsc(), spd=True, backend=backend)
        static = np.asarray(fac.solve(B_in)).reshape(n, n_in) - Phi @ (Bm / w2k[:, None])
        Cm, Ct = sp.csr_matrix(mech.C_m), sp.csr_matrix(mech.C_t)

        def rows(C):
            out = np.zeros((C.shape[0], 2 * kk + n_in))
            out[:, 0:2 * kk:2] = (C @ Phi)
            out[:, 2 * kk:] = C @ static
            return out

        return cls(A=A, B=B, C_m=rows(Cm), C_t=rows(Ct), h=float(h), m=int(H.shape[0]),
                   n_force=int(basis.shape[1]), force_basis=basis,
                   frequencies_hz=np.sqrt(w2k) / (2 * np.pi), tol=float(tol))

    # --- the LoopPlant protocol of simulate/loop_plants.py --------------------------------
    def initial(self) -> np.ndarray:
        """Rest."""
        return np.zeros(self.A.shape[0])

    def step(self, state: np.ndarray, u: np.ndarray, force: np.ndarray | None = None) -> np.ndarray:
        """One period with the cables' ``u`` and the external force (3,) N held."""
        from .loads import force_coordinates

        w = np.concatenate([np.asarray(u, float).reshape(-1),
                            force_coordinates(self.force_basis, force, "modal plant step")])
        return self.A @ state + self.B @ w

    def outputs(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y_m, y_t)``."""
        return self.C_m @ state, self.C_t @ state

    def reduced_state(self, state: np.ndarray) -> None:
        """No reduced basis: another model of the robot has its own state."""
        return None

    def close(self) -> None:
        """Nothing to release."""
