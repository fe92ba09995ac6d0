"""The compressible model as a CasADi expression, integrated by SUNDIALS CVODES (issue 5's compiled baseline).

The right-hand side is the same set of equations as ``_numpy_model.rhs_si`` (SPEC section 1),
written with CasADi's symbolic operations (``fmax``/``fmin`` for the floors and caps, ``tanh``,
``exp``), so that the whole solve runs in compiled code: CVODES (BDF, Newton with a direct
linear solver) with the exact Jacobian that CasADi derives by algorithmic
differentiation. The excitation F_exc(t) is a CasADi cubic B-spline interpolant of the same
tabulated force history that wecjax reads by cubic Hermite interpolation (one integrator per
realization; building it is timed apart).

The solver sees the same scaled states u = y / scale as wecjax and scipy, with scalar
rtol/atol. Outputs are the scaled states on the requested grid (CVODES interpolates them from
its own steps).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

import _numpy_model as npm

__all__ = ["make_integrator", "solve"]

_VOLUME_FLOOR = npm._VOLUME_FLOOR
_EXP_CAP = npm._EXP_CAP


def _rhs(t, y, d, A, B, C, f_exc):
    n = B.shape[0]
    x, v = y[0], y[1]
    z = y[2 : 2 + n]
    p_a, p_b, w_m, q_hp, q_lp = (y[2 + n + i] for i in range(5))

    def valve(dp):
        w = d["w_lam"]
        return d["c_t"] * d["A_v"] * (ca.sqrt(2.0 / d["rho"] * ca.fmax(dp, 0.0) + w * w) - w)

    def accumulator(q, P0, V0, gamma):
        return P0 * (V0 / ca.fmax(V0 - q, _VOLUME_FLOOR * V0)) ** gamma

    p_hp = accumulator(q_hp, d["hp_P0"], d["hp_V0"], d["hp_gamma"])
    p_lp = accumulator(q_lp, d["lp_P0"], d["lp_V0"], d["lp_gamma"])
    q_a1, q_a2 = -valve(p_a - p_hp), valve(p_lp - p_a)
    q_b1, q_b2 = -valve(p_b - p_hp), valve(p_lp - p_b)
    ap, alpha = d["A_p"], d["alpha"]
    f_m = ap * p_a - alpha * ap * p_b
    f_f = d["sigma"] * v + ca.tanh(v / d["v_sign"]) * (d["F_c0"] + d["F_s0"] * ca.exp(-ca.fabs(v) / d["c_s"]))
    up = ca.exp(ca.fmin(d["c_end"] * (x - d["x_end"]), _EXP_CAP))
    down = ca.exp(ca.fmin(-d["c_end"] * (x + d["x_end"]), _EXP_CAP))
    f_end = d["d_end"] * (up + down) * v
    rad = ca.mtimes(ca.DM(C.reshape(1, -1)), z)
    dv = (f_exc - rad - d["S"] * x - f_m - f_f - f_end) / d["m_tot"]
    v_a = ca.fmax(d["V_A0"] - ap * x, _VOLUME_FLOOR * d["V_A0"])
    v_b = ca.fmax(d["V_B0"] + alpha * ap * x, _VOLUME_FLOOR * d["V_B0"])
    dp_a = d["beta"] / v_a * (q_a1 + q_a2 + ap * v)
    dp_b = d["beta"] / v_b * (q_b1 + q_b2 - alpha * ap * v)
    q_m = d["D_m"] * w_m
    dw = (d["D_m"] * (p_hp - p_lp) - d["R_g"] * w_m - d["tau_l"] * ca.tanh(w_m / d["w_loss"])) / d["J"]
    dz = ca.mtimes(ca.DM(A), z) + ca.DM(B.reshape(-1, 1)) * v
    return ca.vertcat(v, dv, dz, dp_a, dp_b, dw, -q_a1 - q_b1 - q_m, q_m - q_a2 - q_b2)


def make_integrator(
    d: dict, A, B, C, scale, t_grid_exc, force, t_out, *, rtol: float, atol: float, max_num_steps: int = 10_000_000, options: dict | None = None
):
    """The CVODES integrator of one realization: x0 (scaled initial state) to the scaled
    states at ``t_out[1:]`` (``t_out[0]`` is the initial time). ``d, A, B, C``:
    ``_numpy_model._derived(extract_params(params)[0])`` and the radiation matrices;
    ``scale``: the state scale; ``force``: the excitation table on ``t_grid_exc``; ``options``:
    further CasADi CVODES options, overriding these (None: CasADi's default; ``cvodes_options.py``).

    The excitation is a (non-parametric) cubic B-spline interpolant of the table, built with
    the integrator; a parametric one (the table as an integrator input) re-fits the spline at
    every evaluation and was 40x slower."""
    n_states = 7 + B.shape[0]
    t = ca.SX.sym("t")
    u = ca.SX.sym("u", n_states)
    interp = ca.interpolant("F_exc", "bspline", [[float(v) for v in t_grid_exc]], [float(v) for v in force])
    ode = _rhs(t, u * ca.DM(scale), d, A, B, C, interp(t)) / ca.DM(scale)
    dae = {"t": t, "x": u, "ode": ode}
    # BDF, Newton, dense direct linear solver with the AD Jacobian (CasADi's defaults), with the
    # Newton convergence coefficient tightened from SUNDIALS's 0.1 to 1e-3: with CasADi's defaults
    # CVODES stops ("the error test failed repeatedly" with h ~ 1e-6 s, an open valve's time scale) on one of
    # the 4 check realizations at every tolerance from 1e-5 to 1e-7, and lowering the maximum
    # BDF order or capping the step does not help; with 1e-3 it finishes all of them from 1e-5
    # to 1e-8, and is no slower (cvodes_options.py, cvodes_options*_2026-12-13.json).
    # Asking for linear_solver="csparse" explicitly made every solve fail here.
    opts = {"abstol": atol, "reltol": rtol, "max_num_steps": max_num_steps, "nonlin_conv_coeff": 1e-3, **(options or {})}
    opts = {k: v for k, v in opts.items() if v is not None}  # None: CasADi's default
    return ca.integrator("cvodes_wec", "cvodes", dae, float(t_out[0]), [float(v) for v in t_out[1:]], opts)


def solve(integ, y0: np.ndarray) -> np.ndarray:
    """Scaled states at the output grid (including the initial time), shape [n_out, n_states]."""
    out = integ(x0=y0)
    xf = np.asarray(out["xf"])  # [n_states, n_out - 1]
    return np.concatenate([y0[None, :], xf.T], axis=0)
