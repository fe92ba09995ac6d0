"""Test helpers: deterministic excitations and small runs, a root finder's decision, and the
reverse-mode replay's recording solve taken apart."""

import importlib
from typing import Callable, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

import wecjax
from wecjax.waves import ExcitationHistory, WaveComponents, excitation_history


def sea(params, hs=4.25, tp=9.5, t1=20.0, seed=0):
    return wecjax.sea_excitation(jax.random.PRNGKey(seed), wecjax.SeaState(hs=hs, tp=tp), params.body, t1)


def regular(params, omega, t1, amplitude=1.0):
    """Excitation of a regular wave of ``amplitude`` [m] at ``omega`` [rad/s]."""
    w = WaveComponents(omega=jnp.array([omega]), amplitude=jnp.array([amplitude]), phase=jnp.zeros(1))
    return excitation_history(w, params.body.excitation_omega, params.body.excitation_gain, t1)


def calm(t1, dt=0.1):
    """No waves."""
    n = int(round(t1 / dt)) + 1
    return ExcitationHistory(t0=jnp.asarray(0.0), dt=jnp.asarray(dt), force=jnp.zeros(n), rate=jnp.zeros(n))


def chord_decision(finder, step, size, prev):
    """What an optimistix root finder decides on an iteration state (iteration, scaled size of
    the last update, of the one before): "stop" (successfully), "go on" or "fail". optimistix
    iterates while the finder neither says stop nor reports a failure."""
    import optimistix as optx

    fn = lambda y, args: (y - 1.0, None)  # noqa: E731
    y = jnp.zeros(2)
    state = finder.init(fn, y, None, {}, jax.ShapeDtypeStruct((2,), jnp.float64), None, frozenset())
    state = eqx.tree_at(lambda s: (s.step, s.diffsize, s.diffsize_prev), state, (jnp.asarray(step), jnp.asarray(size), jnp.asarray(prev)))
    stop, result = finder.terminate(fn, y, None, {}, state, frozenset())
    return ("stop" if bool(stop) else "go on") if result == optx.RESULTS.successful else "fail"


class Recorded(NamedTuple):
    """A recording solve of wecjax.simulate's ReplayAdjoint: what it saved, its stats, the
    accepted steps' times and states that the gradient's replay follows, whether it finished, and
    ``replay(states) -> (ys, stats, finished)``, the replay along those steps from ``states`` (the
    recorded ones or perturbed ones; jit or vmap it)."""

    ys: object
    stats: dict
    step_ts: object
    states: object
    ok: object
    replay: Callable


def recorded_solve(params, exc, ts, *, tol, solver, max_steps) -> Recorded:
    """The compressible model's solve as the forward pass of the default gradient runs it
    (``wecjax.simulate``'s private solve, ``_diffeqsolve``, with the record on), and its replay
    along the recorded steps (``wecjax.adjoint.ReplayController``),
    saving at ``ts``, with rtol = atol = ``tol`` and simulate's PID coefficients."""
    from wecjax import adjoint
    from wecjax.params import traced_floats

    simulate_module = importlib.import_module("wecjax.simulate")  # the package's name is the function
    model = wecjax.Compressible()
    controller = diffrax.PIDController(rtol=tol, atol=tol, pcoeff=0.2, icoeff=0.4)
    diff = (traced_floats(params), exc, model.initial_state(params))
    solve = eqx.Partial(simulate_module._diffeqsolve, model=model, solver=solver, max_steps=max_steps, check_end=True)
    (ys, _, stats), (step_ts, states), ok = jax.jit(lambda d: solve(d, (ts,), controller, diffrax.RecursiveCheckpointAdjoint(), True))(diff)
    follow = adjoint.ReplayController(step_ts, ts[-1], tol, tol, controller.norm)

    def replay(recorded):
        (replayed, _, replay_stats), _, finished = solve(diff, (ts,), follow, diffrax.RecursiveCheckpointAdjoint(), False, recorded)
        return replayed, replay_stats, finished

    return Recorded(ys, stats, step_ts, states, ok, replay)


def exact_stick_slip(params, exc, t1, t_eval, rtol=1e-11):
    """An independent event-driven solution of the incompressible (stick-slip) model, written
    from the equations with numpy and scipy, not from wecjax.model: three modes (sliding up,
    sliding down, stuck at V = 0 exactly), each a smooth ODE integrated by DOP853, switched at
    events located to rtol: V = 0 while sliding, then stuck if the hydrodynamic force
    F = F_exc - C z - S X lies in [R_down(0), R_up(0)], else sliding the way F pushes; while
    stuck, F reaching R_up(0) or R_down(0). Returns the states (len(t_eval), 5 + n):
    X, V, z (n), omega_m, Q_HP, Q_LP, SI units."""
    import math

    import numpy as np
    import scipy.integrate

    f = lambda a: float(np.asarray(a))  # noqa: E731
    b, cyl, oil, va, hp, lp, mo, fr, es = (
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
    A, B, C = (np.asarray(m, float) for m in (b.radiation.A, b.radiation.B, b.radiation.C))
    n = B.shape[0]
    m_tot, S = f(b.mass) + f(b.added_mass_inf), f(b.hydrostatic_stiffness)
    ap, alpha = f(cyl.volume) / (2 * f(cyl.half_length)), f(cyl.area_ratio)
    rho, ct, dv = f(oil.density), f(va.discharge_coefficient), f(va.diameter)
    av = math.pi * dv**2 / 4
    w = f(oil.kinematic_viscosity) * f(va.transition_reynolds) / (2 * ct * dv)
    t0, dt, force, rate = f(exc.t0), f(exc.dt), np.asarray(exc.force, float), np.asarray(exc.rate, float)

    def f_exc(t):  # cubic Hermite through the tabulated force and its rate
        s = (t - t0) / dt
        k = int(min(max(math.floor(s), 0), force.shape[0] - 2))
        u = min(max(s - k, 0.0), 1.0)
        return (
            (2 * u**3 - 3 * u**2 + 1) * force[k]
            + (u**3 - 2 * u**2 + u) * rate[k] * dt
            + (-2 * u**3 + 3 * u**2) * force[k + 1]
            + (u**3 - u**2) * rate[k + 1] * dt
        )

    def drop(q):  # valve pressure drop at flow q >= 0: rho/2 (u^2 + 2 u w), u = q / (c_t A_v)
        u = q / (ct * av)
        return 0.5 * rho * (u * u + 2 * u * w)

    def gas(q, acc):
        return f(acc.precharge_pressure) * (f(acc.gas_volume) / (f(acc.gas_volume) - q)) ** f(acc.gamma)

    def pressures(y):
        return gas(y[3 + n], hp), gas(y[4 + n], lp)

    def resistance(d, speed, p_hp, p_lp):  # F_m + seal friction sliding in direction d at speed >= 0
        if d > 0:
            pa, pb = p_hp + drop(ap * speed), p_lp - drop(alpha * ap * speed)
        else:
            pa, pb = p_lp - drop(ap * speed), p_hp + drop(alpha * ap * speed)
        seal = f(fr.viscous) * d * speed + d * (f(fr.coulomb) + f(fr.stribeck) * math.exp(-speed / f(fr.stribeck_velocity)))
        return ap * pa - alpha * ap * pb + seal

    def drive(t, y):
        return f_exc(t) - float(C @ y[2 : 2 + n]) - S * y[0]

    def rhs(mode):
        def g(t, y):
            x, v = y[0], (0.0 if mode == 0 else y[1])
            p_hp, p_lp = pressures(y)
            out = np.empty_like(y)
            out[0] = v
            if mode == 0:
                out[1] = 0.0
            else:
                end = f(es.d_end) * (math.exp(f(es.c_end) * (x - f(es.x_end))) + math.exp(-f(es.c_end) * (x + f(es.x_end)))) * v
                out[1] = (drive(t, y) - resistance(mode, abs(v), p_hp, p_lp) - end) / m_tot
            out[2 : 2 + n] = A @ y[2 : 2 + n] + B * v
            wm = y[2 + n]
            q_m = f(mo.displacement) * wm
            out[2 + n] = (f(mo.displacement) * (p_hp - p_lp) - f(mo.generator_damping) * wm - f(mo.torque_loss) * math.tanh(wm / f(mo.loss_speed))) / f(
                mo.inertia
            )
            up, down = max(v, 0.0), max(-v, 0.0)
            out[3 + n] = ap * up + alpha * ap * down - q_m
            out[4 + n] = q_m - (alpha * ap * up + ap * down)
            return out

        return g

    def thresholds(t, y):
        p_hp, p_lp = pressures(y)
        return resistance(1, 0.0, p_hp, p_lp), resistance(-1, 0.0, p_hp, p_lp)

    def new_mode(t, y):
        r_up, r_down = thresholds(t, y)
        F = drive(t, y)
        return 1 if F > r_up else (-1 if F < r_down else 0)

    def stop(t, y):
        return y[1]

    def release_up(t, y):
        return drive(t, y) - thresholds(t, y)[0]

    def release_down(t, y):
        return drive(t, y) - thresholds(t, y)[1]

    for e in (stop, release_up, release_down):
        e.terminal = True
    release_up.direction, release_down.direction = 1.0, -1.0
    q_hp = f(hp.gas_volume) * (1 - (f(hp.precharge_pressure) / f(hp.initial_pressure)) ** (1 / f(hp.gamma)))
    q_lp = f(lp.gas_volume) * (1 - (f(lp.precharge_pressure) / f(lp.initial_pressure)) ** (1 / f(lp.gamma)))
    wm0 = f(mo.displacement) * (f(hp.initial_pressure) - f(lp.initial_pressure)) / f(mo.generator_damping)
    y = np.concatenate([np.zeros(2 + n), [wm0, q_hp, q_lp]])
    t, t_eval = 0.0, np.asarray(t_eval, float)
    out = np.full((t_eval.shape[0], y.shape[0]), np.nan)
    mode = new_mode(t, y)
    while t < t1:
        if mode == 0:
            events = [release_up, release_down]
        else:
            stop.direction = -float(mode)
            events = [stop]
        sol = scipy.integrate.solve_ivp(rhs(mode), (t, t1), y, method="DOP853", rtol=rtol, atol=1e-12, events=events, dense_output=True)
        assert sol.status >= 0, sol.message
        t_end = sol.t[-1]
        inside = (t_eval >= t) & (t_eval <= t_end)
        out[inside] = sol.sol(t_eval[inside]).T
        if mode == 0:
            out[inside, 1] = 0.0
        t, y = t_end, sol.y[:, -1].copy()
        if sol.status == 1:
            if mode != 0:  # stopped: stick, or slide on the way the force pushes
                y[1] = 0.0
                mode = new_mode(t, y)
            else:  # released: the force has just reached a threshold
                mode = 1 if sol.t_events[0].size else -1
    return out
