"""The controller for MATLAB: ``.mat`` files under the authors' toolbox's names, and a step.

The SofaDefrost DynamicControl toolbox (``+sofa/sendToSofa.m``) hands its gains to SOFA as

- ``defaultMatrices.mat``: ``Ar``, ``Br``, ``Cr`` (the reduced design model), ``T`` (the
  projection, ``x_r = Tᵀ x`` on ``x = [v; d]``) and ``C`` (the full-order outputs on ``x``);
- ``feedback.mat``: ``L``, ``Li``, ``L_star``;
- ``trackingMatrices.mat``: ``A_star``, ``B_star``, ``C_star`` (the reference model);
- ``obsMatrices.mat``: ``Ae``, ``Be``, ``Ce`` (the extended observer model) and ``obs`` (its
  gain);

and its Python scripts read them with ``scipy.io.loadmat`` under those names. softtrack
writes the same files with the same names and shapes (``Cr`` and ``C`` are the measured
outputs, ``T`` is the effective left basis ``W_r``), plus ``softtrack_controller.mat`` with
every entry of the bundle under the bundle's names, and two functions that run it:
``softtrack_init.m`` and ``softtrack_step.m`` (docs/runtime.md). Every file says in its
header whether the design is certified for the robot.

The MAT header's text is written by softtrack (scipy's carries the time of day): same bundle,
same bytes. This module writes files and computes nothing.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import atomic_target

#: The files written, in order.
MATLAB_FILES = ("defaultMatrices.mat", "feedback.mat", "trackingMatrices.mat", "obsMatrices.mat",
                "softtrack_controller.mat", "softtrack_init.m", "softtrack_step.m")

#: Bytes of a MAT-file version 5 header's descriptive text (the rest: subsystem offset,
#: version, endianness).
MAT_HEADER_TEXT = 116


def _mat_bytes(variables: dict[str, Any], header: str) -> bytes:
    """A MAT-file (version 5) of ``variables`` with ``header`` as its descriptive text."""
    from scipy.io import savemat

    buf = io.BytesIO()
    savemat(buf, variables, format="5", oned_as="column", do_compression=False)
    data = bytearray(buf.getvalue())
    text = header.encode("ascii", "replace")[:MAT_HEADER_TEXT].ljust(MAT_HEADER_TEXT, b" ")
    data[:MAT_HEADER_TEXT] = text
    return bytes(data)


def _write_mat(path: Path, variables: dict[str, Any], header: str) -> Path:
    with atomic_target(path, suffix=".mat") as tmp:
        tmp.write_bytes(_mat_bytes(variables, header))
    return path


def _cell(names) -> np.ndarray:
    out = np.empty((len(names), 1), dtype=object)
    for i, n in enumerate(names):
        out[i, 0] = str(n)
    return out


def _or_empty(a) -> np.ndarray:
    return np.zeros((0, 0)) if a is None else np.asarray(a, float)


def write_matlab(bundle, folder: Path, note: str, *, A_r, B_r, C_r, C_rt, W, C_full) -> list[Path]:
    """Write the toolbox's four ``.mat`` files, ``softtrack_controller.mat`` and the step.

    Parameters
    ----------
    bundle : ControllerBundle
    folder : Path
    note : str
        The certification line.
    A_r, B_r, C_r, C_rt : (r, r), (r, m), (p_m, r), (p_t, r) float
        The reduced design model (measured and tracked outputs).
    W : (2n, r) float
        The effective left basis: ``x_r = Wᵀ x`` (the toolbox's ``T``).
    C_full : (p_m, 2n) sparse
        The measured outputs of the full state ``x = (v, q)`` (the toolbox's ``C``).

    Returns
    -------
    list of Path
    """
    b = bundle
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    short = "certified for the robot" if b.certified else "NOT CERTIFIED for the robot (--allow-uncertified)"
    header = f"MATLAB 5.0 MAT-file, softtrack {b.softtrack_version} controller: {short}"
    common = {"softtrack_note": note, "softtrack_certified": bool(b.certified)}
    files = {
        "defaultMatrices.mat": {"Ar": np.asarray(A_r, float), "Br": np.asarray(B_r, float),
                                "Cr": np.asarray(C_r, float), "T": np.asarray(W, float), "C": C_full},
        "feedback.mat": {"L": b.L, "Li": b.L_i, "L_star": b.L_star},
        "trackingMatrices.mat": {"A_star": b.A_s, "B_star": b.B_s, "C_star": b.C_s},
        "obsMatrices.mat": {"Ae": b.A_o, "Be": b.B_o, "Ce": b.C_o, "obs": b.K_o},
        "softtrack_controller.mat": {
            "h": b.h, "A_o": b.A_o, "B_o": b.B_o, "C_o": b.C_o, "K_o": b.K_o, "q_d": float(b.q_d),
            "L": b.L, "L_star": b.L_star, "L_i": b.L_i, "N_ff": _or_empty(b.N_ff),
            "A_s": b.A_s, "B_s": b.B_s, "C_s": b.C_s, "C_t_reduced": np.asarray(C_rt, float),
            "pretension": b.pretension, "tension_min": b.tension_min, "tension_max": b.tension_max,
            "anti_windup": b.anti_windup, "back_calculation_gain": b.back_calculation_gain,
            "K_aw": _or_empty(b.K_aw), "reference_kind": b.reference_kind, "shaping": b.shaping,
            "preview": float(b.preview), "M_inv": _or_empty(b.M_inv), "CA_kappa": _or_empty(b.CA_kappa),
            "tracked_from_measured": _or_empty(b.tracked_from_measured),
            "measured_names": _cell(b.measured.names), "measured_offset": b.measured.offset,
            "tracked_names": _cell(b.tracked.names), "tracked_offset": b.tracked.offset,
            "cable_names": _cell(b.cables.names), "reference_input_names": _cell(b.reference_input.names),
            "verdict": b.verdict,
        },
    }
    written = [_write_mat(folder / name, {**variables, **common}, header) for name, variables in files.items()]
    for name, text in (("softtrack_init.m", _init_m(note)), ("softtrack_step.m", _step_m(note))):
        path = folder / name
        with atomic_target(path, suffix=".m") as tmp:
            tmp.write_text(text)
        written.append(path)
    return written


def _init_m(note: str) -> str:
    return f"""function state = softtrack_init(ctrl, hold_on_invalid)
%SOFTTRACK_INIT  The softtrack controller at rest (docs/runtime.md).
%   {note}
%   ctrl = load('softtrack_controller.mat'); state = softtrack_init(ctrl);
%   state = softtrack_init(ctrl, true) holds the last tension on a non-finite measurement.
if nargin < 2
    hold_on_invalid = false;
end
state.xi = zeros(size(ctrl.A_o, 1), 1);      % observer state (x_hat; D_hat)
state.x_star = zeros(size(ctrl.A_s, 1), 1);  % reference state
state.x_i = zeros(size(ctrl.L_i, 2), 1);     % integrator
state.applied = zeros(numel(ctrl.pretension), 1);
state.tension = ctrl.pretension(:);
state.measured_offset = ctrl.measured_offset(:);
state.sample = 0;
state.held_samples = 0;
state.hold_on_invalid = logical(hold_on_invalid);
end
"""


def _step_m(note: str) -> str:
    return f"""function [tension, state, status] = softtrack_step(ctrl, state, measured, reference, kind, tracked)
%SOFTTRACK_STEP  One sample of the softtrack controller (docs/runtime.md).
%   {note}
%   [tension, state] = softtrack_step(ctrl, state, measured, wanted, 'wanted')
%       wanted: the tracked outputs ctrl.preview samples ahead (s* by the exact inverse (S1))
%   [tension, state] = softtrack_step(ctrl, state, measured, s_star, 's_star')
%       s_star: a precomputed reference input
%   ... softtrack_step(..., tracked) gives the tracked outputs (else from measured).
%   measured (SI, from the undeformed rest), tension in N; status: 'ok', 'held', or an error.
%   The same update as softtrack_cli.runtime.Controller.
if nargin < 6
    tracked = [];
end
measured = measured(:);
reference = reference(:);
r = size(ctrl.A_s, 1);
m = numel(ctrl.pretension);
if numel(measured) ~= size(ctrl.C_o, 1)
    error('softtrack:measurement', 'measured has %d entries, expected %d', numel(measured), size(ctrl.C_o, 1));
end
if strcmp(kind, 'wanted')
    if ~all(isfinite(reference)), error('softtrack:reference', 'wanted is not finite'); end
    switch ctrl.shaping
        case 'exact-inverse'
            s = ctrl.M_inv * (reference - ctrl.CA_kappa * state.x_star);
        case 'wanted-as-reference'
            s = reference;
        otherwise
            error('softtrack:offline', 'this design forms s* offline: call with kind ''s_star''');
    end
elseif strcmp(kind, 's_star')
    if ~all(isfinite(reference)), error('softtrack:reference', 's_star is not finite'); end
    s = reference;
else
    error('softtrack:kind', 'kind must be ''wanted'' or ''s_star''');
end
valid = all(isfinite(measured)) && (isempty(tracked) || all(isfinite(tracked(:))));
y_ref = ctrl.C_s * state.x_star;
if ~valid
    if ~state.hold_on_invalid
        error('softtrack:measurement', 'sample %d: a measurement is not finite', state.sample);
    end
    state.xi = ctrl.A_o * state.xi + ctrl.B_o * state.applied;
    state.x_star = ctrl.A_s * state.x_star + ctrl.B_s * s;
    state.sample = state.sample + 1;
    state.held_samples = state.held_samples + 1;
    tension = state.tension;
    status = 'held';
    return
end
ym = measured - state.measured_offset;
if isempty(tracked)
    if isempty(ctrl.tracked_from_measured)
        error('softtrack:tracked', 'the tracked outputs are not combinations of the measured ones: pass tracked');
    end
    yt = ctrl.tracked_from_measured * ym;
else
    yt = tracked(:) - ctrl.tracked_offset(:);
end
x_hat = state.xi(1:r);
d_hat = state.xi(r + 1:r + m);
u = -ctrl.L_star * state.x_star - ctrl.L * x_hat - d_hat - ctrl.L_i * state.x_i;
if ~isempty(ctrl.N_ff)
    u = u + ctrl.N_ff * s;
end
u_min = ctrl.tension_min(:) - ctrl.pretension(:);
u_max = ctrl.tension_max(:) - ctrl.pretension(:);
flags = -(u < u_min - 1e-12) + (u > u_max + 1e-12);
ub = min(max(u, u_min), u_max);
state.xi = ctrl.A_o * state.xi + ctrl.B_o * ub + ctrl.K_o * (ym - ctrl.C_o * state.xi);
delta = yt - y_ref;
switch ctrl.anti_windup
    case 'back-calculation'
        delta = delta + ctrl.K_aw * (ub - u);
    case 'conditional'
        if any(flags)
            du = -ctrl.L_i * delta;
            outward = (flags .* du) > 0;
            if any(outward)
                LS = ctrl.L_i(outward, :);
                delta = delta - pinv(LS, 1e-10 * norm(LS)) * (LS * delta);  % numpy's rcond 1e-10
            end
        end
end
state.x_i = state.x_i + delta;
state.x_star = ctrl.A_s * state.x_star + ctrl.B_s * s;
state.applied = ub;
state.tension = ctrl.pretension(:) + ub;
state.sample = state.sample + 1;
tension = state.tension;
status = 'ok';
end
"""
