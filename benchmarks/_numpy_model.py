"""An independent pure-numpy port of the compressible model's right-hand side, for scipy.

Written from the equations (SPEC section 1; the component laws of ``wecjax/pto.py``), not by
calling wecjax: wecjax is used only to read the parameter pytree and the state scale. States
(13 for a 6th-order radiation fit): X, V, z (n), P_A, P_B, omega_m, Q_HP, Q_LP, SI units.

    (m + A_inf) dV/dt = F_exc - C_r z - S X - F_m - F_f - F_end,   dz/dt = A_r z + B_r V
    F_m = A_p P_A - alpha A_p P_B
    V_A = V_A0 - A_p X,  V_B = V_B0 + alpha A_p X        (floored at 1e-3 of V_A0, V_B0)
    dP_A/dt = beta/V_A (q_A1 + q_A2 + A_p V),  dP_B/dt = beta/V_B (q_B1 + q_B2 - alpha A_p V)
    q(dp) = c_t A_v (sqrt(2/rho max(dp, 0) + w^2) - w),  w = nu R_t / (2 c_t D_v)
    q_A1 = -q(P_A - P_HP), q_A2 = q(P_LP - P_A), q_B1 = -q(P_B - P_HP), q_B2 = q(P_LP - P_B)
    P_acc = P0 (V0 / max(V0 - Q, 1e-3 V0))^gamma
    J d(omega_m)/dt = D_m (P_HP - P_LP) - R_g omega_m - tau_l tanh(omega_m / omega_loss)
    dQ_HP/dt = -q_A1 - q_B1 - D_m omega_m,  dQ_LP/dt = D_m omega_m - q_A2 - q_B2
    F_f = sigma V + tanh(V / v_sign) (F_c0 + F_s0 exp(-|V| / c_s))
    F_end = D_end (exp(min(C_end (X - X_end), 60)) + exp(min(-C_end (X + X_end), 60))) V

F_exc(t) is the same piecewise cubic Hermite interpolant of a tabulated (force, rate) history
as ``wecjax.waves.ExcitationHistory.__call__`` (end values held outside the table).

The solver sees scaled states u = y / scale, like ``wecjax.simulate``'s ``scaled_rhs``.
Scalar arithmetic uses ``math`` on Python floats (numpy's per-call overhead dominates for a
13-state system); only the radiation block uses a small matrix product.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["extract_params", "excitation_arrays", "excitation", "rhs_si", "initial_state", "make_rhs", "state_scale"]

_VOLUME_FLOOR = 1e-3
_EXP_CAP = 60.0


def _f(x) -> float:
    return float(np.asarray(x))


def extract_params(params) -> tuple[dict[str, float], np.ndarray, np.ndarray, np.ndarray]:
    """(flat dict of floats, A_r, B_r, C_r) from a ``wecjax.WEC`` pytree (attribute reads only)."""
    b, c, o, va, hp, lp, m, fr, es = (
        params.body,
        params.cylinder,
        params.oil,
        params.valve,
        params.hp,
        params.lp,
        params.motor,
        params.friction,
        params.end_stop,
    )
    p = {
        "mass": _f(b.mass),
        "added_mass_inf": _f(b.added_mass_inf),
        "S": _f(b.hydrostatic_stiffness),
        "L": _f(c.half_length),
        "volume": _f(c.volume),
        "alpha": _f(c.area_ratio),
        "rho": _f(o.density),
        "nu": _f(o.kinematic_viscosity),
        "beta": _f(o.bulk_modulus),
        "D_v": _f(va.diameter),
        "c_t": _f(va.discharge_coefficient),
        "R_t": _f(va.transition_reynolds),
        "hp_P0": _f(hp.precharge_pressure),
        "hp_V0": _f(hp.gas_volume),
        "hp_gamma": _f(hp.gamma),
        "hp_Pinit": _f(hp.initial_pressure),
        "lp_P0": _f(lp.precharge_pressure),
        "lp_V0": _f(lp.gas_volume),
        "lp_gamma": _f(lp.gamma),
        "lp_Pinit": _f(lp.initial_pressure),
        "D_m": _f(m.displacement),
        "J": _f(m.inertia),
        "R_g": _f(m.generator_damping),
        "tau_l": _f(m.torque_loss),
        "w_loss": _f(m.loss_speed),
        "sigma": _f(fr.viscous),
        "F_c0": _f(fr.coulomb),
        "F_s0": _f(fr.stribeck),
        "c_s": _f(fr.stribeck_velocity),
        "v_sign": _f(fr.sign_velocity),
        "x_end": _f(es.x_end),
        "c_end": _f(es.c_end),
        "d_end": _f(es.d_end),
    }
    rad = params.body.radiation
    return p, np.asarray(rad.A, float), np.asarray(rad.B, float), np.asarray(rad.C, float)


def _derived(p: dict) -> dict:
    """Piston area, rest chamber volumes, valve area and laminar velocity, total mass."""
    d = dict(p)
    d["A_p"] = p["volume"] / (2.0 * p["L"])
    d["V_A0"] = d["A_p"] * p["L"]
    d["V_B0"] = p["alpha"] * d["V_A0"]
    d["A_v"] = math.pi * p["D_v"] ** 2 / 4.0
    d["w_lam"] = p["nu"] * p["R_t"] / (2.0 * p["c_t"] * p["D_v"])
    d["m_tot"] = p["mass"] + p["added_mass_inf"]
    return d


def excitation_arrays(history) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(t0, dt, force, rate) as numpy from an (un-batched) ``ExcitationHistory``."""
    return _f(history.t0), _f(history.dt), np.asarray(history.force, float), np.asarray(history.rate, float)


def excitation(t: float, t0: float, dt: float, force: np.ndarray, rate: np.ndarray) -> float:
    """Cubic Hermite F_exc(t), the formula of ``ExcitationHistory.__call__``."""
    n = force.shape[-1]
    s = (t - t0) / dt
    k = int(min(max(math.floor(s), 0), n - 2))
    u = min(max(s - k, 0.0), 1.0)
    f0, f1 = float(force[k]), float(force[k + 1])
    d0, d1 = float(rate[k]) * dt, float(rate[k + 1]) * dt
    u2 = u * u
    u3 = u2 * u
    return (2 * u3 - 3 * u2 + 1) * f0 + (u3 - 2 * u2 + u) * d0 + (-2 * u3 + 3 * u2) * f1 + (u3 - u2) * d1


def _valve(dp: float, d: dict) -> float:
    w = d["w_lam"]
    return d["c_t"] * d["A_v"] * (math.sqrt(2.0 / d["rho"] * max(dp, 0.0) + w * w) - w)


def _accumulator(q: float, P0: float, V0: float, gamma: float) -> float:
    gas = max(V0 - q, _VOLUME_FLOOR * V0)
    return P0 * (V0 / gas) ** gamma


def rhs_si(t: float, y: np.ndarray, d: dict, A: np.ndarray, B: np.ndarray, C: np.ndarray, exc) -> np.ndarray:
    """dy/dt in SI units. ``d`` from ``_derived(extract_params(...)[0])``; ``exc`` = (t0, dt, force, rate)."""
    n = B.shape[0]
    x, v = float(y[0]), float(y[1])
    z = y[2 : 2 + n]
    p_a, p_b, w_m, q_hp, q_lp = (float(s) for s in y[2 + n : 7 + n])

    p_hp = _accumulator(q_hp, d["hp_P0"], d["hp_V0"], d["hp_gamma"])
    p_lp = _accumulator(q_lp, d["lp_P0"], d["lp_V0"], d["lp_gamma"])
    q_a1 = -_valve(p_a - p_hp, d)
    q_a2 = _valve(p_lp - p_a, d)
    q_b1 = -_valve(p_b - p_hp, d)
    q_b2 = _valve(p_lp - p_b, d)

    ap, alpha = d["A_p"], d["alpha"]
    f_exc = excitation(t, *exc)
    f_m = ap * p_a - alpha * ap * p_b
    f_f = d["sigma"] * v + math.tanh(v / d["v_sign"]) * (d["F_c0"] + d["F_s0"] * math.exp(-abs(v) / d["c_s"]))
    up = math.exp(min(d["c_end"] * (x - d["x_end"]), _EXP_CAP))
    down = math.exp(min(-d["c_end"] * (x + d["x_end"]), _EXP_CAP))
    f_end = d["d_end"] * (up + down) * v
    dv = (f_exc - float(C @ z) - d["S"] * x - f_m - f_f - f_end) / d["m_tot"]

    v_a = max(d["V_A0"] - ap * x, _VOLUME_FLOOR * d["V_A0"])
    v_b = max(d["V_B0"] + alpha * ap * x, _VOLUME_FLOOR * d["V_B0"])
    dp_a = d["beta"] / v_a * (q_a1 + q_a2 + ap * v)
    dp_b = d["beta"] / v_b * (q_b1 + q_b2 - alpha * ap * v)

    q_m = d["D_m"] * w_m
    dw = (d["D_m"] * (p_hp - p_lp) - d["R_g"] * w_m - d["tau_l"] * math.tanh(w_m / d["w_loss"])) / d["J"]

    out = np.empty(7 + n)
    out[0] = v
    out[1] = dv
    out[2 : 2 + n] = A @ z + B * v
    out[2 + n :] = (dp_a, dp_b, dw, -q_a1 - q_b1 - q_m, q_m - q_a2 - q_b2)
    return out


def initial_state(p: dict, n: int) -> np.ndarray:
    """At rest at mid-stroke, chambers at the LP initial pressure, accumulators at their initial
    pressures (Q = V0 (1 - (P0/P)^(1/gamma))), motor at D_m (P_HP - P_LP) / R_g."""
    q_hp = p["hp_V0"] * (1.0 - (p["hp_P0"] / p["hp_Pinit"]) ** (1.0 / p["hp_gamma"]))
    q_lp = p["lp_V0"] * (1.0 - (p["lp_P0"] / p["lp_Pinit"]) ** (1.0 / p["lp_gamma"]))
    w0 = p["D_m"] * (p["hp_Pinit"] - p["lp_Pinit"]) / max(p["R_g"], 1e-12)
    y0 = np.zeros(7 + n)
    y0[2 + n :] = (p["lp_Pinit"], p["lp_Pinit"], w0, q_hp, q_lp)
    return y0


def state_scale(params) -> np.ndarray:
    """The scale wecjax's solver uses, ``Compressible().state_scale(params)``, as numpy."""
    import wecjax

    return np.asarray(wecjax.Compressible().state_scale(params), float)


def make_rhs(params, excitation_history, scale: np.ndarray | None = None):
    """f(t, u) on scaled states u = y / scale, for ``scipy.integrate.solve_ivp``.

    ``params``: a ``wecjax.WEC``; ``excitation_history``: one (un-batched) ``ExcitationHistory``.
    No Jacobian is provided: scipy's implicit methods finite-difference it.
    """
    p, A, B, C = extract_params(params)
    d = _derived(p)
    exc = excitation_arrays(excitation_history)
    scale = state_scale(params) if scale is None else np.asarray(scale, float)

    def f(t, u):
        return rhs_si(t, u * scale, d, A, B, C, exc) / scale

    f.scale = scale
    f.y0 = initial_state(p, B.shape[0])
    return f
