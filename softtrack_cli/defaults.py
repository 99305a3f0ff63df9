"""The library's defaults that the config also offers as keys: one home for each, with its reason.

Each value here is the keyword default of the library function that uses it (imported there
under the name that module has always used, e.g. ``reduction.order.DAMPING_THRESHOLD``) and
the default of its config key (``Field(defaults.DAMPING_THRESHOLD, ...)`` in
:mod:`softtrack_cli.config`), so a benchmark or a test that calls the library gets the same
η, order and design as ``softtrack run``. tests/test_config.py checks that every such config
default *is* its constant.

The module imports nothing, so that the config (and ``softtrack config-doc``) can read it
without loading SciPy or the numerics.
"""

from __future__ import annotations

# --------------------------------------------------------------------------------------
# reduce: the order criterion (reduction/order.py, method.md §3 "The order", §8)
# --------------------------------------------------------------------------------------

#: Relative tolerance on each DC-gain singular value (the failure it guards against is a
#: singular value off by orders of magnitude: 1e-5 instead of 0.043).
DC_RTOL: float = 0.05

#: Tolerance on the relative H2 error (56).
H2_TOL: float = 0.01

#: Damping-ratio threshold of a "lightly damped" mode, which the order must contain up to
#: ``NYQUIST_FACTOR`` × Nyquist. The trunk's Rayleigh damping gives about 7 % at its first two
#: bending modes and ~8.5 % at 1.5× Nyquist; 0.2 keeps all of them with room for a material
#: damped twice as much (the value ``softtrack run`` and the README's figures have used).
DAMPING_THRESHOLD: float = 0.2

#: Factor on the Nyquist frequency up to which lightly damped modes must be kept: leaving the
#: 15 Hz mode of the trunk (1.2× Nyquist at h = 0.04 s) out destabilised the robot (§8).
NYQUIST_FACTOR: float = 1.5

#: Relative distance between a mode's pole and a reduced pole that "contains" it.
POLE_RTOL: float = 0.05

# --------------------------------------------------------------------------------------
# reduce: the reduction methods (reduction/irka.py, bt.py, norms.py, prereduce.py)
# --------------------------------------------------------------------------------------

#: IRKA's stopping tolerance on the relative shift change max_i |σ_i⁺ − σ_i|/|σ_i| (the trunk
#: run oscillated at 2e-4 at r = 4, 6; converged runs reach 1e-8 quickly).
IRKA_SHIFT_TOL: float = 1e-6

#: IRKA's iteration cap (the trunk run at r = 8 converged in well under 30).
IRKA_MAX_ITER: int = 60

#: Relative ADI residual ``‖WᵀW‖₂ / ‖B̃ᵀB̃‖₂`` at which LR-ADI stops: HSVs below about this
#: fraction of the largest are not resolved, which is far below any useful order.
ADI_RESIDUAL_TOL: float = 1e-10

#: Maximum number of ADI steps (each one sparse shifted factorisation and solve); a complex
#: pair counts as one step because its double step needs one solve.
ADI_MAX_STEPS: int = 150

#: Frequency points of the H∞ sweep (log-spaced up to Nyquist) and refinement rounds.
HINF_POINTS: int = 60

#: POD singular values (mass inner product) below this fraction of the largest are dropped
#: by the pre-reduction. Default trunk (240 snapshots): 22 of them are above it, the rest fall
#: to the 1e-16 rounding floor; the pre-reduced model's H2 error is 8.5e-12 for any rtol ≤
#: 1e-10 (the resolution of the impulse-response H2 computation itself), 3.4e-7 at 1e-6.
PREREDUCE_SV_RTOL: float = 1e-12

#: Cap on the pre-reduction basis size k (an n × k dense block; at the 590k-state trunk,
#: n = 295k, 600 columns are 1.4 GB; the small model's shifted factorisations are dense k × k).
PREREDUCE_MAX_BASIS: int = 600

# --------------------------------------------------------------------------------------
# the accurate plant (model/plant.py, method.md §8)
# --------------------------------------------------------------------------------------

#: Substeps per control period of the generalised-α plant: 20 gives η within 10 % of its
#: 40-substep value on the trunk (method.md §8 used 10). With h = 0.04 s, Δt = 2 ms puts a 12 Hz
#: mode at ωΔt ≈ 0.15, where the decay-rate error of generalised-α, second order in ωΔt, is
#: about a quarter of the 1.5 % it has at 10 substeps.
DEFAULT_SUBSTEPS: int = 20

#: Spectral radius at infinity ρ∞: 0.8 damps the stiff FEM modes by 0.8 per substep (about
#: 0.01 per control period with 20 substeps), while the damping ratio of the modes below the
#: Nyquist frequency stays within 2 % of the continuous one (tests/test_plant.py).
DEFAULT_RHO_INF: float = 0.8

# --------------------------------------------------------------------------------------
# bound: the workspace excitations (bound/sampling.py, method.md §4)
# --------------------------------------------------------------------------------------

#: At most this many corners of the tension box are simulated: all 2^m corners up to m = 6
#: cables; beyond, a deterministic subset (see :func:`~softtrack_cli.bound.sampling.box_corners`).
DEFAULT_MAX_CORNERS: int = 64

#: Random piecewise-constant tension trajectories of the sampling, beside the corner steps and
#: the chirps (the count ``softtrack run`` has used for the trunk's and the beam's η).
DEFAULT_N_RANDOM: int = 32

#: Hold time of the random tensions, s: twice the period of the trunk's first bending mode
#: (4 Hz), so that each hold excites the structure's transient as well as its static response.
DEFAULT_HOLD_TIME: float = 0.5

#: Chirps (sinusoidal sweeps from ``DEFAULT_F_MIN`` up to Nyquist) of the sampling.
DEFAULT_N_CHIRP: int = 16

#: Lowest chirp frequency, Hz: below the first bending mode of the trunk (4 Hz).
DEFAULT_F_MIN: float = 0.2

#: Margin on the workspace level ``c = margin × max‖x_r‖²`` of (41): 1 claims the level set
#: the sampled trajectories reached and no more (a margin above 1 would claim states that were
#: never simulated, so η would not be known there).
LEVEL_MARGIN: float = 1.0

# --------------------------------------------------------------------------------------
# synth-observer: the PI observer LMI (29) (lmi/observer.py, method.md §5)
# --------------------------------------------------------------------------------------

#: Decay rate α_o of (29), the authors' toolbox value (method.md §5): the observer error then
#: decays at least like 0.92^k, faster than the controller's default α_c = 0.05.
OBSERVER_DECAY_RATE: float = 0.15

#: Gain-bound constant κ of ``[[−κ P_o, K̃_o], [K̃_oᵀ, −I]] ≺ 0`` (the authors' toolbox value,
#: method.md §5): ``K_o'ᵀ P'_o K_o' ≺ κ I``, so ``‖K'_o‖ < √κ``.
OBSERVER_GAIN_BOUND: float = 10.0

#: Weight of the tie-breaker ``‖K̃'_o‖_F`` beside ``γ_o`` in the objective. The optimum of
#: ``γ_o`` alone is degenerate (``γ_o ≥ 1`` is reached by a whole family of gains, up to huge
#: ones); this weight picks a small gain from that family at a few % more ``γ_o``.
GAIN_TIE_BREAK: float = 1e-2

#: Smallest acceptable ratio σ_min/σ_max of the DC gain C_m (I − A_r)⁻¹ B_r (method.md §5:
#: judge rank by conditioning). Below it the weakest unknown-input direction would be
#: reconstructed with a gain 10⁴ times that of the strongest: noise, not estimation.
DC_GAIN_RCOND_TOL: float = 1e-4

#: Strict margin δ of every observer LMI (``≺ −δ I``); with ``P'_o ⪰ I`` the LMI's entries are
#: O(1) or larger, so 1e-6 is far above Clarabel's 1e-8 accuracy yet negligible for the design.
OBSERVER_LMI_MARGIN: float = 1e-6

# --------------------------------------------------------------------------------------
# synth-controller: the tracking LMI (33') (lmi/controller.py, method.md §6)
# --------------------------------------------------------------------------------------

#: Decay rate α_c of (33'): V decays at least like 0.95^k and the state like ρ^k < 0.975^k
#: (time constant 40 samples, 1.6 s at h = 0.04 s), so a disturbance is forgotten within a few
#: seconds whatever the weights. Without it (33') returned ρ = 0.99998 (method.md §6); more is
#: often infeasible because the reference model's modes cannot be moved (they need
#: ρ(A_r*)² < 1 − α_c) and lightly damped plant modes need large gains.
CONTROLLER_DECAY_RATE: float = 0.05

#: Gain-bound constant κ_c: with ``X_t ⪰ I`` it gives ``‖B_r K_c‖₂ < 10``: the feedback may
#: change the reduced state by at most 10 times its size per sample, which excludes only the
#: huge gains an unbounded optimum tends to. The observer's κ = 10 (‖B_r K_c‖ < 3.2) made
#: (33') infeasible at α_c = 0.05 on a 4-input r = 12 test chain that needs ‖B_r K_c‖ ≈ 5.
CONTROLLER_GAIN_BOUND: float = 100.0

#: Strict margin δ of the controller LMIs (``≺ −δ I``), as the observer's.
CONTROLLER_LMI_MARGIN: float = 1e-6

#: Bound x̄ on the condition number of X_t (``X_t ⪯ x̄ t I``): without it the optimum is not
#: attained (lmi/controller.py). It is active at the optimum: on the beam, CVXOPT's optimum of
#: Σ μβ lies at cond X_t = x̄ for x̄ = 1e4 and 1e5 alike, and the squared gains keep falling
#: with x̄ (1e5: a 4.6× lower objective than 1e4, but a loop at ρ = 0.950 instead of 0.892
#: and ‖K_c‖ 133 instead of 1.9e3, which had not settled its tip error in the beam's
#: point-to-point scenario). 1e4 keeps the loop as fast as its reference model allows and the
#: LMI well conditioned. Clarabel stops before reaching the bound (cond 6e3 on the beam, at
#: an objective 2.7× CVXOPT's): its "optimal" on this LMI is its own tolerance, not the optimum.
CONDITION_BOUND: float = 1e4

#: Factor on the real parts of the reduced model's poles that places the lags of the decoupled
#: reference (``controller.reference: decoupled``): the authors' toolbox value.
REFERENCE_POLE_FACTOR: float = 1.5

# --------------------------------------------------------------------------------------
# certify (lmi/stein.py, lmi/iss_verify.py, lmi/fullorder.py, method.md §7)
# --------------------------------------------------------------------------------------

#: Tolerance of the golden-section search on α, relative to α_max = 1 − ρ(G)²: the radius is
#: flat near its minimum (a 1e-3 change of α moves it by ~1e-6 relative).
ALPHA_TOL: float = 1e-3

#: Margin of the (35) re-check, relative to each row: the matrix is scaled exactly by powers
#: of two to unit-size diagonal and proved ``≺ −margin·I``. 1e-11 is above Rump's rounding
#: shift (≈ n²u/2 ≈ 3e-13 at n = 72) and the assembly error radius, and below what the
#: strictness slack makes (measured: 1e-8 to 1e-6).
VERIFY_MARGIN_REL: float = 1e-11

#: Relative accuracy asked of ARPACK's Ritz values: 1e-8 makes a verdict "ρ < 1" reliable for
#: any loop with a margin above 1e-6.
ARPACK_TOL: float = 1e-8

# --------------------------------------------------------------------------------------
# simulate (simulate/loop_plants.py, simulate/scenarios.py)
# --------------------------------------------------------------------------------------

#: Truncation of the impulse-response plant: the energy of the impulse responses has fallen to
#: (1e-9)² of its peak, so the neglected tail is ~1e-9 of the peak response (far below the
#: 0.1 mm = 1e-2 relative accuracy tracking is judged at, and below the truncation error of
#: the integrator itself).
IMPULSE_TOL: float = 1e-9

#: Factor beyond the static linear workspace of the ``beyond-workspace`` scenario.
BEYOND_FACTOR: float = 1.5

#: Rest before a scenario's first move, s: five control periods at h = 0.04 s, so that every
#: plot and metric starts from the equilibrium the loop was designed at.
SCENARIO_LEAD: float = 0.2

#: Time on target before the push and after it, s, in the ``push`` scenario: 2.5 times the 1.6 s
#: time constant the default decay rate CONTROLLER_DECAY_RATE bounds, so that the loop has settled on the target before the push and the recovery is seen to its end.
PUSH_SETTLE: float = 4.0
PUSH_AFTER: float = 4.0
