"""The designed controller on a robot: the controller bundle and a numpy-only runtime.

Everything one sample of the controller needs is in a :class:`ControllerBundle`, written as
one JSON text file (``controller_bundle.json``, :func:`write_bundle` / :func:`read_bundle`;
docs/artifacts.md). :class:`Controller` runs it, one call per control period ``h``. It is the
code path of stage ``simulate`` too: :func:`~softtrack_cli.simulate.closed_loop.
simulate_closed_loop` calls :meth:`Controller.step_with_s_star` every sample, so a simulated
run and the runtime agree bit for bit by construction. This module needs numpy and the
standard library only (it runs in SOFA's Python, on a robot's computer, in a ROS 2 node).

One sample ``k`` (docs/runtime.md writes it out), with the observer state ``ξ = (x̂_r, D̂_u)``,
the reference state ``x_r*``, the integrator ``x_i``::

    u_k   = −L* x_r*,k − L x̂_r,k − d̂_u,k − L_i x_i,k + N_ff s*_k          (15), (20)
    λ_k   = clip(λ0 + u_k, λ_min, λ_max),   ū_k = λ_k − λ0                  (returned: λ_k)
    ξ_k+1 = A_o ξ_k + B_o ū_k + K_o (y_m,k − C_o ξ_k)                      (11)
    x_i,k+1 = x_i,k + (y_t,k − C_s x_r*,k) + anti-windup term
    x_r*,k+1 = A_s x_r*,k + B_s s*_k                                        (9)

``y_m,k`` is the measurement minus its operating-point offset, ``y_t,k`` the tracked outputs
(``T y_m,k`` when they are combinations of the measured ones, else given). The model-following
law (method.md §6b) is ``L* = −L``, ``N_ff = I``. ``s*_k`` is either given (a series computed
offline, :meth:`Controller.step_with_s_star`) or computed online from the wanted trajectory
``κ`` samples ahead by the exact inverse (S1) (:meth:`Controller.step`)::

    s*_k = M⁻¹ (w_{k+κ} − C_s A_s^κ x_r*,k)

Anti-windup (the modes of :data:`ANTI_WINDUP_MODES`, as in simulate): ``"back-calculation"``
adds ``K_aw (ū_k − u_k)`` with ``K_aw = −k_aw L_i⁺``; ``"conditional"`` drops the part of the
increment that would drive a saturated cable further out, ``Δ − L_S⁺ L_S Δ``; ``"none"``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import ArtifactError, InputError

#: What a bundle file says it is (its ``format`` entry).
BUNDLE_FORMAT = "softtrack-controller-bundle"
#: Layout version of the bundle; a reader refuses any other, naming both.
BUNDLE_SCHEMA_VERSION = 1
#: File name of the bundle in an artifact folder.
BUNDLE_FILE = "controller_bundle.json"

#: The anti-windup modes of the integrator (module docstring); the first is the default.
ANTI_WINDUP_MODES = ("back-calculation", "conditional", "none")
#: Default anti-windup mode: back-calculation keeps integrating the directions that are not
#: saturated and pulls a saturated command back to its limit.
DEFAULT_ANTI_WINDUP = ANTI_WINDUP_MODES[0]
#: Default back-calculation gain ``k_aw``: 1 resets the saturated part of the integral action
#: in one sample (deadbeat). Values in (0, 2) keep the correction itself stable; smaller
#: values let the command stay beyond the limit for ~1/k_aw samples.
DEFAULT_BACK_CALCULATION_GAIN = 1.0
#: A cable counts as saturated when its command is beyond a limit by more than this (N):
#: well below any meaningful tension, well above rounding of ``λ0 + u``.
SATURATION_TOL = 1e-12
#: Relative tolerance of the pseudo-inverses of the anti-windup (rank decisions on L_i).
PINV_RTOL = 1e-10

#: How ``s*`` can be formed on line (:class:`ControllerBundle` ``shaping``):
#: ``"exact-inverse"``: (S1) from the wanted trajectory ``κ`` samples ahead;
#: ``"wanted-as-reference"``: ``s*_k = w_k`` (the paper's decoupled reference, unshaped);
#: ``"offline"``: only a precomputed series (least-squares shaping, the static inverse of the
#: ``plant`` reference, or a design without an exact bounded inverse).
SHAPING_MODES = ("exact-inverse", "wanted-as-reference", "offline")
#: What :class:`Controller` does with a measurement that is not finite (the first is the default).
INVALID_MEASUREMENT_MODES = ("raise", "hold")


class MeasurementError(InputError):
    """A measurement (or a reference) handed to :class:`Controller` is NaN, infinite or of the
    wrong length; the message names the signal and the sample."""


# --------------------------------------------------------------------------------------
# the anti-windup and the limits (one home: simulate imports these)
# --------------------------------------------------------------------------------------


def clip_command(u: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The applied input and the saturation flags of a command ``u`` (m,) N.

    Parameters
    ----------
    u : (m,) float, N
        Command about the pretension.
    u_min, u_max : (m,) float, N
        ``λ_min − λ0`` and ``λ_max − λ0``.

    Returns
    -------
    u_applied : (m,) float, N
        ``clip(u, u_min, u_max)``: ``λ = λ0 + u_applied`` lies in ``[λ_min, λ_max]``.
    flags : (m,) int8
        −1 at ``λ_min``, +1 at ``λ_max``, 0 inside (beyond a limit by more than
        :data:`SATURATION_TOL`).
    """
    flags = np.zeros(u.shape, dtype=np.int8)
    flags[u < u_min - SATURATION_TOL] = -1
    flags[u > u_max + SATURATION_TOL] = 1
    return np.clip(u, u_min, u_max), flags


def anti_windup_gain(L_i: np.ndarray, gain: float = DEFAULT_BACK_CALCULATION_GAIN) -> np.ndarray:
    """``K_aw = −k_aw L_i⁺``, (p_t, m): back-calculation of the integrator (module docstring).

    The correction changes the next command by ``−L_i K_aw (ū − u) = k_aw Π (ū − u)``,
    ``Π = L_i L_i⁺`` the projector on the range of ``L_i`` (``Π = I`` for a square tracking
    problem): with ``k_aw = 1`` the integral part of a saturated command is pulled back to
    the limit in one sample.
    """
    return -float(gain) * np.linalg.pinv(L_i, rcond=PINV_RTOL)


def conditional_increment(delta: np.ndarray, L_i: np.ndarray, flags: np.ndarray) -> np.ndarray:
    """The integrator increment without its part that drives saturated cables further out.

    With ``S`` the cables at a limit for which ``(−L_i Δ)_j`` points outward, ``Δ`` becomes
    ``Δ − L_S⁺ L_S Δ`` (``L_S`` the rows ``S`` of ``L_i``): the saturated cables do not see
    the increment, the other directions keep integrating.

    Parameters
    ----------
    delta : (p_t,) float
        ``y_t − y_t*``.
    L_i : (m, p_t) float
    flags : (m,) int8
        From :func:`clip_command`.
    """
    if not np.any(flags):
        return delta
    du = -L_i @ delta  # change of the next command
    outward = (flags * du) > 0
    if not np.any(outward):
        return delta
    LS = L_i[outward]
    return delta - np.linalg.pinv(LS, rcond=PINV_RTOL) @ (LS @ delta)


def conditional_projections(L_i: np.ndarray) -> np.ndarray:
    """``L_S⁺`` for every set ``S`` of saturated cables, for a controller without a
    pseudo-inverse at run time (the C export).

    Returns
    -------
    (2^m, p_t, m) float
        Entry ``mask`` (bit ``j`` set: cable ``j`` in ``S``) holds ``L_S⁺`` in the columns of
        ``S`` (in cable order) and zeros elsewhere, so that ``L_S⁺ L_S Δ`` is
        ``table[mask] @ (L_i Δ masked to S)``; entry 0 is zero.
    """
    L_i = np.asarray(L_i, float)
    m, p_t = L_i.shape
    table = np.zeros((1 << m, p_t, m))
    for mask in range(1, 1 << m):
        rows = [j for j in range(m) if mask >> j & 1]
        table[mask][:, rows] = np.linalg.pinv(L_i[rows], rcond=PINV_RTOL)
    return table


# --------------------------------------------------------------------------------------
# the bundle
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SignalSet:
    """Names, units and operating-point offsets of one group of signals.

    Attributes
    ----------
    names : tuple of str
        In the order of the vectors the controller takes or returns.
    units : tuple of str
        SI unit of each (``"m"``, ``"N"``).
    meaning : tuple of str
        What each one is, in words (a marker coordinate, a cable's shortening, ...).
    offset : (p,) float or None
        The signal at the operating point (pretension ``λ0``), in its unit: the runtime
        subtracts it from what the sensors give (None: no offset, e.g. a command).
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    meaning: tuple[str, ...] = ()
    offset: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "units", tuple(str(u) for u in self.units))
        object.__setattr__(self, "meaning", tuple(str(u) for u in self.meaning))
        if len(self.units) != len(self.names):
            raise InputError(f"signal units: {len(self.units)} for {len(self.names)} names")
        if self.meaning and len(self.meaning) != len(self.names):
            raise InputError(f"signal meanings: {len(self.meaning)} for {len(self.names)} names")
        if self.offset is not None:
            off = np.asarray(self.offset, float).reshape(-1)
            if off.size != len(self.names):
                raise InputError(f"signal offsets: {off.size} for {len(self.names)} names")
            object.__setattr__(self, "offset", off)

    @classmethod
    def generic(cls, prefix: str, count: int, unit: str, offset: bool = True) -> "SignalSet":
        """``prefix1 … prefixN`` in one unit, zero offsets (a loop built without names)."""
        names = tuple(f"{prefix}{j + 1}" for j in range(count))
        return cls(names, (unit,) * count, (), np.zeros(count) if offset else None)


@dataclass(frozen=True)
class ControllerBundle:
    """Every matrix and constant one sample of the controller needs (module docstring).

    Sizes: ``r`` reduced states, ``N = (q_d + 1) m`` disturbance states, ``n_o = r + N``,
    ``m`` cables, ``p_m`` measured and ``p_t`` tracked outputs, ``m_s`` entries of ``s*``.

    Attributes
    ----------
    h : float, s
        Control period.
    A_o, B_o, C_o, K_o : (n_o, n_o), (n_o, m), (p_m, n_o), (n_o, p_m) float
        Observer (11), in physical units (outputs in m, inputs in N).
    q_d : int
        Disturbance model order.
    L, L_star : (m, r) float, N per state unit
        Gains on ``x̂_r`` and on ``x_r*``.
    L_i : (m, p_t) float, N/(m·sample)
        Gain on the integrator.
    N_ff : (m, m_s) float or None
        Feedforward ``u_ff = N_ff s*`` (None: off).
    A_s, B_s, C_s : (r, r), (r, m_s), (p_t, r) float
        Reference model (9).
    pretension, tension_min, tension_max : (m,) float, N
        ``λ0``, ``λ_min``, ``λ_max``.
    anti_windup : str
        One of :data:`ANTI_WINDUP_MODES`.
    back_calculation_gain : float
        ``k_aw`` (used by ``"back-calculation"``).
    K_aw : (p_t, m) float or None
        ``−k_aw L_i⁺`` for ``"back-calculation"``, else None.
    reference_kind : str
        ``"model-following"``, ``"decoupled"`` or ``"plant"``.
    shaping : str
        One of :data:`SHAPING_MODES`.
    preview : int
        ``κ``: :meth:`Controller.step` takes the wanted outputs ``κ`` samples ahead (0 for
        ``"wanted-as-reference"``).
    M_inv, CA_kappa : (m_s, p_t), (p_t, r) float or None
        ``M⁻¹ = (C_s A_s^{κ−1} B_s)⁻¹`` and ``C_s A_s^κ`` of (S1) (``"exact-inverse"`` only).
    tracked_from_measured : (p_t, p_m) float or None
        ``T`` with ``C_t = T C_m`` when the tracked outputs are combinations of the measured
        ones (then the tracked outputs need not be given), else None.
    measured, tracked : SignalSet
        Outputs, with their operating-point offsets.
    cables : SignalSet
        Cable tensions (N), in the order of ``λ``.
    reference_input : SignalSet
        The entries of ``s*``.
    certified : bool or None
        The certificate's verdict ``certified_for_robot`` (None: not judged, e.g. a loop
        built inside ``simulate``).
    verdict : str
        The certificate's level (``"robot"``, ``"design-model"``, ``"none"``), or ``""``.
    provenance : dict of str -> str
        Content hashes of the artifacts the bundle came from.
    softtrack_version : str
    """

    h: float
    A_o: np.ndarray
    B_o: np.ndarray
    C_o: np.ndarray
    K_o: np.ndarray
    q_d: int
    L: np.ndarray
    L_star: np.ndarray
    L_i: np.ndarray
    N_ff: np.ndarray | None
    A_s: np.ndarray
    B_s: np.ndarray
    C_s: np.ndarray
    pretension: np.ndarray
    tension_min: np.ndarray
    tension_max: np.ndarray
    anti_windup: str = DEFAULT_ANTI_WINDUP
    back_calculation_gain: float = DEFAULT_BACK_CALCULATION_GAIN
    K_aw: np.ndarray | None = None
    reference_kind: str = "model-following"
    shaping: str = "offline"
    preview: int = 0
    M_inv: np.ndarray | None = None
    CA_kappa: np.ndarray | None = None
    tracked_from_measured: np.ndarray | None = None
    measured: SignalSet | None = None
    tracked: SignalSet | None = None
    cables: SignalSet | None = None
    reference_input: SignalSet | None = None
    certified: bool | None = None
    verdict: str = ""
    provenance: dict = field(default_factory=dict)
    softtrack_version: str = ""

    def __post_init__(self) -> None:
        def arr(name: str, shape: tuple[int, ...] | None = None, optional: bool = False,
                infinite: bool = False) -> None:
            value = getattr(self, name)
            if value is None:
                if optional:
                    return
                raise InputError(f"controller bundle: {name} is missing")
            a = np.array(value, dtype=float)
            if shape is not None and a.shape != shape:
                raise InputError(f"controller bundle: {name} has shape {a.shape}, expected {shape}")
            if not np.all(np.isfinite(a) | (infinite & np.isinf(a))):
                raise InputError(f"controller bundle: {name} has non-finite entries")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

        arr("A_o")
        n_o = self.A_o.shape[0]
        arr("A_o", (n_o, n_o))
        arr("B_o")
        m = self.B_o.shape[1]
        arr("B_o", (n_o, m))
        arr("C_o")
        p_m = self.C_o.shape[0]
        arr("C_o", (p_m, n_o))
        arr("K_o", (n_o, p_m))
        arr("L")
        r = self.L.shape[1]
        arr("L", (m, r))
        arr("L_star", (m, r))
        arr("L_i")
        p_t = self.L_i.shape[1]
        arr("L_i", (m, p_t))
        arr("A_s", (r, r))
        arr("B_s")
        m_s = self.B_s.shape[1]
        arr("B_s", (r, m_s))
        arr("C_s", (p_t, r))
        arr("N_ff", (m, m_s), optional=True)
        for name in ("pretension", "tension_min", "tension_max"):
            object.__setattr__(self, name, np.atleast_1d(np.asarray(getattr(self, name), float)))
            arr(name, (m,), infinite=name != "pretension")  # no limit: ±inf (a linear check)
        if n_o < r + m:
            raise InputError(f"controller bundle: {n_o} observer states cannot hold x̂_r ({r}) and d̂_u ({m})")
        if not (np.all(self.tension_min <= self.pretension) and np.all(self.pretension <= self.tension_max)):
            raise InputError("controller bundle: need tension_min ≤ pretension ≤ tension_max per cable")
        if self.anti_windup not in ANTI_WINDUP_MODES:
            raise InputError(f"controller bundle: anti_windup must be one of {ANTI_WINDUP_MODES}, got "
                             f"{self.anti_windup!r}")
        if not 0.0 < float(self.back_calculation_gain) < 2.0:
            raise InputError(f"controller bundle: back_calculation_gain must lie in (0, 2), got "
                             f"{self.back_calculation_gain}")
        object.__setattr__(self, "back_calculation_gain", float(self.back_calculation_gain))
        if self.anti_windup == "back-calculation" and self.K_aw is None:
            object.__setattr__(self, "K_aw", anti_windup_gain(self.L_i, self.back_calculation_gain))
        if self.anti_windup != "back-calculation":
            object.__setattr__(self, "K_aw", None)
        arr("K_aw", (p_t, m), optional=True)
        if self.shaping not in SHAPING_MODES:
            raise InputError(f"controller bundle: shaping must be one of {SHAPING_MODES}, got {self.shaping!r}")
        if self.shaping == "exact-inverse":
            arr("M_inv", (m_s, p_t))
            arr("CA_kappa", (p_t, r))
            if int(self.preview) < 1:
                raise InputError(f"controller bundle: the exact inverse needs a preview κ ≥ 1, got {self.preview}")
        else:
            object.__setattr__(self, "M_inv", None)
            object.__setattr__(self, "CA_kappa", None)
            if self.shaping == "wanted-as-reference":
                if m_s != p_t:
                    raise InputError(f"controller bundle: s* = w needs one entry of s* per tracked output "
                                     f"({m_s} ≠ {p_t})")
                object.__setattr__(self, "preview", 0)
        object.__setattr__(self, "preview", int(self.preview))
        arr("tracked_from_measured", (p_t, p_m), optional=True)
        if not (math.isfinite(float(self.h)) and float(self.h) > 0):
            raise InputError(f"controller bundle: h must be a positive period, got {self.h!r} s")
        object.__setattr__(self, "h", float(self.h))
        object.__setattr__(self, "q_d", int(self.q_d))
        defaults = {"measured": SignalSet.generic("measured", p_m, "m"),
                    "tracked": SignalSet.generic("tracked", p_t, "m"),
                    "cables": SignalSet.generic("cable", m, "N", offset=False),
                    "reference_input": SignalSet.generic("s_star", m_s, "N", offset=False)}
        sizes = {"measured": p_m, "tracked": p_t, "cables": m, "reference_input": m_s}
        for name, default in defaults.items():
            value = getattr(self, name)
            if value is None:
                object.__setattr__(self, name, default)
            elif len(value.names) != sizes[name]:
                raise InputError(f"controller bundle: {len(value.names)} {name} names for {sizes[name]} signals")
        for name in ("measured", "tracked"):
            sig = getattr(self, name)
            if sig.offset is None:
                object.__setattr__(self, name, replace(sig, offset=np.zeros(sizes[name])))
        object.__setattr__(self, "provenance", dict(self.provenance))

    # sizes -----------------------------------------------------------------------------
    @property
    def r(self) -> int:
        """Reduced order."""
        return self.L.shape[1]

    @property
    def m(self) -> int:
        """Cables."""
        return self.B_o.shape[1]

    @property
    def n_observer(self) -> int:
        """Observer states ``r + N``."""
        return self.A_o.shape[0]

    @property
    def p_m(self) -> int:
        """Measured outputs."""
        return self.C_o.shape[0]

    @property
    def p_t(self) -> int:
        """Tracked outputs."""
        return self.L_i.shape[1]

    @property
    def m_s(self) -> int:
        """Entries of ``s*``."""
        return self.B_s.shape[1]

    @property
    def u_min(self) -> np.ndarray:
        """``λ_min − λ0``, (m,) N."""
        return self.tension_min - self.pretension

    @property
    def u_max(self) -> np.ndarray:
        """``λ_max − λ0``, (m,) N."""
        return self.tension_max - self.pretension

    @classmethod
    def from_loop(cls, design: Any, limits: Any, *, feedforward: bool | None = None,
                  anti_windup: str = DEFAULT_ANTI_WINDUP,
                  back_calculation_gain: float = DEFAULT_BACK_CALCULATION_GAIN,
                  **extra: Any) -> "ControllerBundle":
        """The bundle of a designed loop (a :class:`~softtrack_cli.lmi.loop.LoopDesign`) and
        its actuator limits (``pretension``, ``tension_min``, ``tension_max``).

        Parameters
        ----------
        design : LoopDesign
        limits : ActuatorLimits or TensionLimits
        feedforward : bool or None
            Keep ``N_ff``; None: as designed.
        anti_windup, back_calculation_gain
            As in simulate.
        **extra
            Other :class:`ControllerBundle` fields (names, offsets, shaping, certificate).

        Raises
        ------
        InputError
            ``feedforward=True`` for a design without ``N_ff``, inconsistent sizes.
        """
        if feedforward is None:
            feedforward = design.feedforward is not None
        if feedforward and design.feedforward is None:
            raise InputError("feedforward is on but the design has no feedforward matrix N_ff")
        if anti_windup not in ANTI_WINDUP_MODES:
            raise InputError(f"anti_windup must be one of {ANTI_WINDUP_MODES}, got {anti_windup!r}")
        if not 0.0 < back_calculation_gain < 2.0:
            raise InputError(f"back_calculation_gain must lie in (0, 2), got {back_calculation_gain}")
        K_aw = anti_windup_gain(design.L_i, back_calculation_gain) if anti_windup == "back-calculation" else None
        return cls(
            h=float(design.reduced.h), A_o=design.A_o, B_o=design.B_o, C_o=design.C_o, K_o=design.K_o,
            q_d=int(design.q_d), L=design.L, L_star=design.L_star, L_i=design.L_i,
            N_ff=design.feedforward if feedforward else None,
            A_s=design.A_s, B_s=design.B_s, C_s=design.C_s,
            pretension=limits.pretension, tension_min=limits.tension_min, tension_max=limits.tension_max,
            anti_windup=anti_windup, back_calculation_gain=back_calculation_gain, K_aw=K_aw,
            reference_kind=str(design.reference_kind), **extra)


# --------------------------------------------------------------------------------------
# the bundle as a file
# --------------------------------------------------------------------------------------


def _matrix(a: np.ndarray | None) -> Any:
    return None if a is None else np.asarray(a, float).tolist()


def _signals(s: SignalSet) -> dict[str, Any]:
    out: dict[str, Any] = {"names": list(s.names), "units": list(s.units)}
    if s.meaning:
        out["meaning"] = list(s.meaning)
    if s.offset is not None:
        out["offset"] = np.asarray(s.offset, float).tolist()
    return out


def bundle_document(bundle: ControllerBundle) -> dict[str, Any]:
    """The bundle as the JSON document of docs/artifacts.md (plain lists and numbers)."""
    certified = bundle.certified
    about = ("softtrack controller bundle (docs/runtime.md): u = -L_star x_star - L xhat - dhat - L_i x_i"
             + (" + N_ff s_star" if bundle.N_ff is not None else "")
             + f"; tensions lambda = clip(pretension + u, tension_min, tension_max); h = {bundle.h!r} s. "
             + ("certified for the robot" if certified else
                "NOT CERTIFIED for the robot (exported with --allow-uncertified)" if certified is False
                else "not judged by a certificate"))
    return {
        "_about": about,
        "format": BUNDLE_FORMAT,
        "schema_version": BUNDLE_SCHEMA_VERSION,
        "softtrack_version": bundle.softtrack_version,
        "certificate": {"certified_for_robot": certified, "verdict": bundle.verdict},
        "provenance": dict(sorted(bundle.provenance.items())),
        "h": bundle.h,
        "sizes": {"r": bundle.r, "q_d": bundle.q_d, "n_observer": bundle.n_observer, "m": bundle.m,
                  "p_m": bundle.p_m, "p_t": bundle.p_t, "m_s": bundle.m_s},
        "signals": {"measured": _signals(bundle.measured), "tracked": _signals(bundle.tracked),
                    "cables": _signals(bundle.cables), "reference_input": _signals(bundle.reference_input)},
        "actuators": {"pretension": bundle.pretension.tolist(), "tension_min": bundle.tension_min.tolist(),
                      "tension_max": bundle.tension_max.tolist()},
        "observer": {"A_o": _matrix(bundle.A_o), "B_o": _matrix(bundle.B_o), "C_o": _matrix(bundle.C_o),
                     "K_o": _matrix(bundle.K_o), "q_d": bundle.q_d},
        "controller": {"L": _matrix(bundle.L), "L_star": _matrix(bundle.L_star), "L_i": _matrix(bundle.L_i),
                       "N_ff": _matrix(bundle.N_ff)},
        "reference_model": {"kind": bundle.reference_kind, "A_s": _matrix(bundle.A_s),
                            "B_s": _matrix(bundle.B_s), "C_s": _matrix(bundle.C_s)},
        "shaping": {"online": bundle.shaping, "preview": bundle.preview, "M_inv": _matrix(bundle.M_inv),
                    "CA_kappa": _matrix(bundle.CA_kappa)},
        "anti_windup": {"mode": bundle.anti_windup, "back_calculation_gain": bundle.back_calculation_gain,
                        "K_aw": _matrix(bundle.K_aw)},
        "tracked_from_measured": _matrix(bundle.tracked_from_measured),
    }


def bundle_text(bundle: ControllerBundle) -> str:
    """The bundle file's text: JSON, one number per line, keys sorted (same bundle, same bytes).

    Raises
    ------
    InputError
        A non-finite number (strict JSON has none; every C, MATLAB and ROS parser reads the file).
    """
    try:
        return json.dumps(bundle_document(bundle), indent=1, sort_keys=True, allow_nan=False,
                          ensure_ascii=False) + "\n"
    except ValueError as exc:
        raise InputError(f"controller bundle: {exc} (tension limits and gains must be finite)") from None


def _get(doc: Mapping[str, Any], path: str, where: str) -> Any:
    node: Any = doc
    for key in path.split("."):
        if not isinstance(node, Mapping) or key not in node:
            raise ArtifactError(f"{where}: entry '{path}' is missing from the controller bundle")
        node = node[key]
    return node


def _array(doc: Mapping[str, Any], path: str, where: str, optional: bool = False) -> np.ndarray | None:
    value = _get(doc, path, where)
    if value is None:
        if optional:
            return None
        raise ArtifactError(f"{where}: entry '{path}' of the controller bundle is null")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ArtifactError(f"{where}: entry '{path}' of the controller bundle is not a numeric array") from None
    return arr


def _signal_set(doc: Mapping[str, Any], path: str, where: str) -> SignalSet:
    node = _get(doc, path, where)
    if not isinstance(node, Mapping):
        raise ArtifactError(f"{where}: entry '{path}' of the controller bundle must be a mapping")
    off = node.get("offset")
    return SignalSet(tuple(_get(doc, f"{path}.names", where)), tuple(_get(doc, f"{path}.units", where)),
                     tuple(node.get("meaning", ())), None if off is None else np.asarray(off, float))


def bundle_from_document(doc: Mapping[str, Any], where: str = "controller bundle") -> ControllerBundle:
    """A :class:`ControllerBundle` from its JSON document.

    Raises
    ------
    ArtifactError
        Not a bundle, a bundle of another schema version (both versions named), a missing or
        malformed entry.
    """
    if not isinstance(doc, Mapping) or doc.get("format") != BUNDLE_FORMAT:
        got = doc.get("format") if isinstance(doc, Mapping) else type(doc).__name__
        raise ArtifactError(f"{where}: not a softtrack controller bundle (format {got!r}, expected "
                            f"{BUNDLE_FORMAT!r})")
    version = doc.get("schema_version")
    if version != BUNDLE_SCHEMA_VERSION:
        raise ArtifactError(
            f"{where}: controller bundle schema version {version!r}, this softtrack "
            f"({doc.get('softtrack_version', '?')} wrote it) reads schema version {BUNDLE_SCHEMA_VERSION}; "
            "export the bundle again with this softtrack (`softtrack export CONFIG`)")
    cert = _get(doc, "certificate", where)
    try:
        return ControllerBundle(
            h=float(_get(doc, "h", where)),
            A_o=_array(doc, "observer.A_o", where), B_o=_array(doc, "observer.B_o", where),
            C_o=_array(doc, "observer.C_o", where), K_o=_array(doc, "observer.K_o", where),
            q_d=int(_get(doc, "observer.q_d", where)),
            L=_array(doc, "controller.L", where), L_star=_array(doc, "controller.L_star", where),
            L_i=_array(doc, "controller.L_i", where), N_ff=_array(doc, "controller.N_ff", where, optional=True),
            A_s=_array(doc, "reference_model.A_s", where), B_s=_array(doc, "reference_model.B_s", where),
            C_s=_array(doc, "reference_model.C_s", where),
            pretension=_array(doc, "actuators.pretension", where),
            tension_min=_array(doc, "actuators.tension_min", where),
            tension_max=_array(doc, "actuators.tension_max", where),
            anti_windup=str(_get(doc, "anti_windup.mode", where)),
            back_calculation_gain=float(_get(doc, "anti_windup.back_calculation_gain", where)),
            K_aw=_array(doc, "anti_windup.K_aw", where, optional=True),
            reference_kind=str(_get(doc, "reference_model.kind", where)),
            shaping=str(_get(doc, "shaping.online", where)),
            preview=int(_get(doc, "shaping.preview", where)),
            M_inv=_array(doc, "shaping.M_inv", where, optional=True),
            CA_kappa=_array(doc, "shaping.CA_kappa", where, optional=True),
            tracked_from_measured=_array(doc, "tracked_from_measured", where, optional=True),
            measured=_signal_set(doc, "signals.measured", where),
            tracked=_signal_set(doc, "signals.tracked", where),
            cables=_signal_set(doc, "signals.cables", where),
            reference_input=_signal_set(doc, "signals.reference_input", where),
            certified=None if cert.get("certified_for_robot") is None else bool(cert["certified_for_robot"]),
            verdict=str(cert.get("verdict", "")),
            provenance=dict(_get(doc, "provenance", where)),
            softtrack_version=str(doc.get("softtrack_version", "")),
        )
    except InputError as exc:
        raise ArtifactError(f"{where}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ArtifactError(f"{where}: malformed controller bundle: {exc}") from None


def read_bundle(path: str | Path) -> ControllerBundle:
    """Read a bundle file (:data:`BUNDLE_FILE`).

    Raises
    ------
    ArtifactError
        Missing, not JSON, not a bundle, another schema version, malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"{path}: controller bundle not found; write it with `softtrack export CONFIG`")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ArtifactError(f"{path}: unreadable controller bundle: {exc}") from None
    return bundle_from_document(doc, str(path))


def write_bundle(path: str | Path, bundle: ControllerBundle) -> Path:
    """Write :func:`bundle_text` to ``path`` through a temporary file and a rename (as
    :func:`softtrack_cli.artifacts.write_text_atomic` does; that module needs h5py, the
    runtime only numpy)."""
    import os
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = bundle_text(bundle)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


# --------------------------------------------------------------------------------------
# the runtime
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepRecord:
    """What one :class:`Controller` sample did.

    Attributes
    ----------
    sample : int
        ``k``.
    command : (m,) float, N
        ``u_k`` before the limits.
    applied : (m,) float, N
        ``ū_k = λ_k − λ0``.
    tension : (m,) float, N
        ``λ_k``, what was returned.
    saturation : (m,) int8
        −1 at ``λ_min``, +1 at ``λ_max``, 0 inside.
    s_star : (m_s,) float
        The reference input used.
    reference_output : (p_t,) float
        ``y_t*,k = C_s x_r*,k``.
    held : bool
        The measurement was invalid and the last tension was held (``on_invalid="hold"``).
    """

    sample: int
    command: np.ndarray
    applied: np.ndarray
    tension: np.ndarray
    saturation: np.ndarray
    s_star: np.ndarray
    reference_output: np.ndarray
    held: bool = False


class Controller:
    """The designed controller, one sample per call (module docstring; docs/runtime.md).

    Build it with :meth:`from_bundle`; call :meth:`step` (the wanted trajectory ``κ`` samples
    ahead, shaped on line by (S1)) or :meth:`step_with_s_star` (a precomputed ``s*``) once per
    period ``h``; each returns the cable tensions ``λ_k`` (N) to apply now and hold for one
    period. Everything starts at rest (:meth:`reset`).

    Parameters
    ----------
    bundle : ControllerBundle
    on_invalid : {"raise", "hold"}
        A measurement that is NaN, infinite (or a tracked vector that is) raises
        :class:`MeasurementError` (``"raise"``, default); with ``"hold"`` the last tension is
        returned again, the observer predicts with it without a correction, the integrator
        holds, and the reference moves on (the sample is counted in :attr:`held_samples`).
        A vector of the wrong length, or a non-finite reference, always raises.
    measured_offset : (p_m,) float or None
        The measured outputs at the operating point, replacing the bundle's (the linear
        model's prediction; a robot's sensors read their own, e.g. at rest under ``λ0``).
    """

    def __init__(self, bundle: ControllerBundle, *, on_invalid: str = INVALID_MEASUREMENT_MODES[0],
                 measured_offset: Sequence[float] | None = None) -> None:
        if on_invalid not in INVALID_MEASUREMENT_MODES:
            raise InputError(f"on_invalid must be one of {INVALID_MEASUREMENT_MODES}, got {on_invalid!r}")
        self.bundle = bundle
        self.on_invalid = on_invalid
        b = bundle
        self._r, self._m, self._p_m, self._p_t, self._m_s = b.r, b.m, b.p_m, b.p_t, b.m_s
        self.set_measured_offset(b.measured.offset if measured_offset is None else measured_offset)
        self.tracked_offset = b.tracked.offset
        self._t_off = self.tracked_offset if np.any(self.tracked_offset) else None
        self._u_min, self._u_max = b.u_min, b.u_max
        self.reset()

    @classmethod
    def from_bundle(cls, source: "ControllerBundle | str | Path", *, allow_uncertified: bool = False,
                    on_invalid: str = INVALID_MEASUREMENT_MODES[0],
                    measured_offset: Sequence[float] | None = None) -> "Controller":
        """A controller from a bundle or a bundle file.

        Parameters
        ----------
        source : ControllerBundle, str or Path
        allow_uncertified : bool
            Accept a bundle whose design is not certified for the robot.
        on_invalid, measured_offset
            As in the class.

        Raises
        ------
        ArtifactError
            An unreadable bundle, another schema version.
        InputError
            An uncertified design without ``allow_uncertified``.
        """
        bundle = source if isinstance(source, ControllerBundle) else read_bundle(source)
        if bundle.certified is False and not allow_uncertified:
            raise InputError(f"the controller bundle's design is NOT certified for the robot (verdict "
                             f"{bundle.verdict or 'none'}); pass allow_uncertified=True to run it anyway")
        return cls(bundle, on_invalid=on_invalid, measured_offset=measured_offset)

    def set_measured_offset(self, offset: Sequence[float]) -> None:
        """Replace the measured outputs at the operating point (p_m,), in their SI units: what
        the sensors read when the robot rests under ``λ0`` (the bundle's are the linear
        model's, without gravity). The tracked outputs are derived from the corrected
        measurements."""
        b = self.bundle
        off = np.array(offset, dtype=float).reshape(-1)
        if off.shape != (b.p_m,) or not np.all(np.isfinite(off)):
            raise InputError(f"measured_offset must be {b.p_m} finite numbers ({', '.join(b.measured.names)}), "
                             f"got shape {off.shape}")
        self.measured_offset = off
        self._m_off = off if np.any(off) else None

    # state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to rest: observer, reference model and integrator at 0, tensions at ``λ0``."""
        b = self.bundle
        self._xi = np.zeros(b.n_observer)
        self._x_star = np.zeros(b.r)
        self._x_i = np.zeros(b.p_t)
        self._last_tension = b.pretension.copy()
        self._last_applied = np.zeros(b.m)
        self.sample = 0
        self.held_samples = 0
        self.last: StepRecord | None = None

    @property
    def observer_state(self) -> np.ndarray:
        """``ξ = (x̂_r, D̂_u)``, (n_o,)."""
        return self._xi

    @property
    def x_hat(self) -> np.ndarray:
        """``x̂_r``, (r,)."""
        return self._xi[:self._r]

    @property
    def d_hat(self) -> np.ndarray:
        """``d̂_u``, (m,) N."""
        return self._xi[self._r:self._r + self._m]

    @property
    def reference_state(self) -> np.ndarray:
        """``x_r*``, (r,)."""
        return self._x_star

    @property
    def integrator(self) -> np.ndarray:
        """``x_i``, (p_t,)."""
        return self._x_i

    def reference_output(self) -> np.ndarray:
        """``y_t* = C_s x_r*`` of the current sample, (p_t,)."""
        return self.bundle.C_s @ self._x_star

    # inputs ----------------------------------------------------------------------------
    def _vector(self, value: Any, size: int, what: str, names: Sequence[str]) -> np.ndarray:
        try:
            v = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise MeasurementError(f"sample {self.sample}: {what} is not numeric") from None
        if v.ndim != 1 or v.size != size:
            raise MeasurementError(f"sample {self.sample}: {what} has shape {v.shape}, expected ({size},) "
                                   f"({', '.join(names)})")
        return v

    def _bad(self, v: np.ndarray, what: str, names: Sequence[str]) -> str | None:
        if np.all(np.isfinite(v)):
            return None
        j = int(np.flatnonzero(~np.isfinite(v))[0])
        return f"sample {self.sample}: {what}[{j}] ({names[j]}) is {float(v[j])!r}"

    def _outputs(self, measured: Any, tracked: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """``(y_m, y_t)`` about the operating point, or None for an invalid measurement that
        is held."""
        b = self.bundle
        ym = self._vector(measured, self._p_m, "measured", b.measured.names)
        why = self._bad(ym, "measured", b.measured.names)
        if tracked is None:
            if b.tracked_from_measured is None:
                raise MeasurementError(
                    f"sample {self.sample}: this design's tracked outputs ({', '.join(b.tracked.names)}) are not "
                    "combinations of the measured ones: pass tracked=")
            yt = None
        else:
            yt = self._vector(tracked, self._p_t, "tracked", b.tracked.names)
            why = why or self._bad(yt, "tracked", b.tracked.names)
        if why is not None:
            if self.on_invalid == "raise":
                raise MeasurementError(why + " (on_invalid='hold' holds the last tension instead)")
            return None
        if self._m_off is not None:
            ym = ym - self._m_off
        if yt is None:
            yt = b.tracked_from_measured @ ym
        elif self._t_off is not None:
            yt = yt - self._t_off
        return ym, yt

    # one sample ------------------------------------------------------------------------
    def step(self, measured: Any, wanted: Any, *, tracked: Any = None) -> np.ndarray:
        """One sample with ``s*`` shaped on line from the wanted trajectory.

        Parameters
        ----------
        measured : (p_m,) float
            The sensors now, in the bundle's order and SI units (m): marker coordinates and
            cable shortenings, from the undeformed rest; the operating-point offset is
            subtracted here.
        wanted : (p_t,) float
            The wanted tracked outputs ``κ`` samples ahead, ``w_{k+κ}`` (``κ`` =
            ``bundle.preview``; ``κ = 0``: now), about the operating point, m. From rest the
            first ``κ`` reference outputs are 0: start a trajectory at rest.
        tracked : (p_t,) float or None
            The tracked outputs now; None: ``T · measured`` (bundle ``tracked_from_measured``).

        Returns
        -------
        (m,) float, N
            Cable tensions ``λ_k`` in ``[λ_min, λ_max]``.

        Raises
        ------
        MeasurementError
            A measurement of the wrong length, or non-finite with ``on_invalid="raise"``; a
            non-finite wanted sample.
        InputError
            The design's ``s*`` is formed offline only (use :meth:`step_with_s_star`).
        """
        b = self.bundle
        w = self._vector(wanted, self._p_t, "wanted", b.tracked.names)
        why = self._bad(w, "wanted", b.tracked.names)
        if why is not None:
            raise MeasurementError(why)
        if b.shaping == "exact-inverse":
            s = b.M_inv @ (w - b.CA_kappa @ self._x_star)
        elif b.shaping == "wanted-as-reference":
            s = w
        else:
            raise InputError(
                f"this design's reference input s* ({b.reference_kind} reference) is formed offline only "
                "(least-squares shaping or a static inverse): pass the precomputed s* with step_with_s_star")
        return self._advance(measured, tracked, s)

    def step_with_s_star(self, measured: Any, s_star: Any, *, tracked: Any = None) -> np.ndarray:
        """One sample with a given reference input ``s*_k`` (a series computed offline).

        Parameters
        ----------
        measured : (p_m,) float
            As in :meth:`step`.
        s_star : (m_s,) float
            ``s*_k`` in the bundle's ``reference_input`` units (N about ``λ0`` for the
            model-following law).
        tracked : (p_t,) float or None
            As in :meth:`step`.

        Returns
        -------
        (m,) float, N
            Cable tensions ``λ_k``.
        """
        s = self._vector(s_star, self._m_s, "s_star", self.bundle.reference_input.names)
        why = self._bad(s, "s_star", self.bundle.reference_input.names)
        if why is not None:
            raise MeasurementError(why)
        return self._advance(measured, tracked, s)

    def _advance(self, measured: Any, tracked: Any, s: np.ndarray) -> np.ndarray:
        """The update of the module docstring (the order of simulate, operation for operation)."""
        b = self.bundle
        outputs = self._outputs(measured, tracked)
        xi, x_star, x_i = self._xi, self._x_star, self._x_i
        y_ref = b.C_s @ x_star
        if outputs is None:  # hold: predict with the held input, integrator frozen
            ub = self._last_applied
            self._xi = b.A_o @ xi + b.B_o @ ub
            self._x_star = b.A_s @ x_star + b.B_s @ s
            self.last = StepRecord(self.sample, ub.copy(), ub.copy(), self._last_tension.copy(),
                                   np.zeros(self._m, np.int8), s, y_ref, held=True)
            self.sample += 1
            self.held_samples += 1
            return self._last_tension.copy()
        ym, yt = outputs
        r, m = self._r, self._m
        x_hat, d_hat = xi[:r], xi[r:r + m]
        u = -b.L_star @ x_star - b.L @ x_hat - d_hat - b.L_i @ x_i
        if b.N_ff is not None:
            u = u + b.N_ff @ s
        ub, flags = clip_command(u, self._u_min, self._u_max)
        self._xi = b.A_o @ xi + b.B_o @ ub + b.K_o @ (ym - b.C_o @ xi)
        delta = yt - y_ref
        if b.anti_windup == "back-calculation":
            delta = delta + b.K_aw @ (ub - u)
        elif b.anti_windup == "conditional":
            delta = conditional_increment(delta, b.L_i, flags)
        self._x_i = x_i + delta
        self._x_star = b.A_s @ x_star + b.B_s @ s
        tension = b.pretension + ub
        self._last_applied, self._last_tension = ub, tension
        self.last = StepRecord(self.sample, u, ub, tension, flags, s, y_ref)
        self.sample += 1
        return tension.copy()
