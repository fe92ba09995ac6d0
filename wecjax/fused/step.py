"""One step attempt of every lane: the stages, the error norm, the end pass that is also the
next step's start, the samples check across a switch, the dense output's sample slots, and the
step-size controller (diffrax's PID formula, coefficients and clipping, lane by lane)."""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..results import SimulationResult
from .solver import FusedSolver
from .stages import _Lanes, _checks_samples

# A lane's status: still integrating, or its outcome (wecjax.SimulationResult's codes, as Python
# ints so that the loop's int32 carry keeps its type). A returned solution holds outcomes only.
RUNNING = -1
DONE, FAILED, EVENT = int(SimulationResult.SUCCESSFUL), int(SimulationResult.SOLVER_FAILED), int(SimulationResult.EVENT)


class StepContext(NamedTuple):
    """What every step attempt of one solve shares: the settings, the per-lane functions
    (:func:`wecjax.fused.stages._step_functions`), the arguments and the solve's grid."""

    integrator: FusedSolver
    args: object
    f_b: Callable
    fj_b: Callable
    kappa_b: Callable | None
    stages: Callable
    initial_matrix: Callable
    event_b: Callable | None
    t0: object
    t_end: object
    sample_dt: float
    n_samples: int
    h_max: float
    h_min: float
    pcoeff: float
    icoeff: float
    rtol_n: object
    atol_n: object
    n_inner: int


def _hermite(theta, ends):
    """Cubic Hermite samples (..., K, n, B) at theta (..., K, 1, B) on the ends (..., 4, n, B)
    (u0, h f0, u1, h f1) of steps."""
    th2, th3 = theta * theta, theta * theta * theta
    e = lambda i: ends[..., i, None, :, :]  # noqa: E731
    return (2 * th3 - 3 * th2 + 1) * e(0) + (th3 - 2 * th2 + theta) * e(1) + (-2 * th3 + 3 * th2) * e(2) + (th3 - th2) * e(3)


def _sample_slots(t0, sample_dt: float, n_samples: int, k_max: int, next_sample, t, h, t1, accept):
    """The sample slots of steps (t, t + h] ending at t1, lanes (B,): the indices (K, B) of the
    ``k_max`` samples from ``next_sample`` on (samples at t0 + i sample_dt), their positions
    theta (K, 1, B) in the steps, and whether each is inside an ``accept``-ed step (and the
    grid). One place for the solve's writes and the reverse pass's replays, which must agree."""
    idx = next_sample[None] + jnp.arange(k_max)[:, None]
    ts = t0 + idx * sample_dt
    inside = accept[None] & (idx <= n_samples) & (ts <= t1[None] + 1e-9 * sample_dt)
    theta = jnp.clip((ts - t[None]) / h[None], 0.0, 1.0)[:, None]
    return idx, theta, inside


def _end_pass(c: StepContext, s: _Lanes, t1, u1):
    """f, df/dt and the Jacobian at a step's end, which are the next step's start values and the
    dense output's end slope, and whether they are finite."""
    if c.integrator.matrix_reuse is None:
        f1, (dfdt1, jac1) = c.fj_b(t1, u1, c.args)
        return f1, dfdt1, jac1, jnp.all(jnp.isfinite(f1), axis=0) & jnp.all(jnp.isfinite(jac1), axis=(0, 1))
    # A kept matrix: the Jacobian is formed when a matrix is (esdirk_stages), so s.jac and s.dfdt
    # stay those of the solve's start, unused after it. (A non-finite Jacobian then fails the
    # Newton iteration of every attempt from that state, and the lane fails.)
    f1 = c.f_b(t1, u1, c.args)
    return f1, s.dfdt, s.jac, jnp.all(jnp.isfinite(f1), axis=0)


def _interior_check(c: StepContext, s: _Lanes, u1, ends, interior, scale, err, finite):
    """The error norm, raised for a step across a switch whose interpolant misses its interior
    stage (``Valves.check_samples``)."""
    if not (_checks_samples(c.integrator) and interior is not None and c.kappa_b is not None):
        return err
    sw0, sw1 = c.kappa_b(s.u, c.args)[1], c.kappa_b(u1, c.args)[1]
    if sw0 is None:
        return err
    switched = jnp.any((sw0 > 0) != (sw1 > 0), axis=0)
    c_mid, z_mid = interior
    mid = _hermite(jnp.full((1, 1, u1.shape[-1]), c_mid, u1.dtype), ends)[0]
    err_mid = jnp.sqrt(jnp.mean(((mid - z_mid) / scale) ** 2, axis=0))
    return jnp.where(switched & finite, jnp.maximum(err, err_mid), err)


def _next_step(c: StepContext, s: _Lanes, h, err, finite, accept):
    """diffrax's PID controller (pcoeff, icoeff; dcoeff = 0), same clipping: the next step size
    and 1 / err. The step sizes are held fixed under differentiation, as diffrax's controller
    holds them."""
    ctrl, order = c.integrator.controller, float(c.integrator.order)
    inv_err = jax.lax.stop_gradient(jnp.where(finite, 1.0 / jnp.maximum(err, 1e-10), 0.0))
    fac = ctrl.safety * inv_err ** ((c.pcoeff + c.icoeff) / order) * s.inv_err_prev ** (-c.pcoeff / order)
    fac = jnp.clip(fac, jnp.where(accept, ctrl.factor_min_accepted, ctrl.factor_min), jnp.where(accept, ctrl.factor_max, ctrl.safety))
    fac = jnp.where(finite, fac, ctrl.factor_min)
    # After a rejection, the next accepted step may not grow (Hairer & Wanner's RODAS rule).
    fac = jnp.where(accept & s.rejected_last, jnp.minimum(fac, 1.0), fac)
    return jnp.minimum(h * fac, c.h_max), inv_err


def attempt(c: StepContext, s: _Lanes):
    """One step attempt of every running lane (finished lanes compute on a harmless step and keep
    their state): (the lanes after it, (sample positions theta, the step's ends), the sample rows
    to write, (accepted, t, h, next sample, inner stages) for the reverse pass's record)."""
    k_max = c.integrator.max_samples_per_step
    running = s.status == RUNNING
    remaining = c.t_end - s.t
    last = s.h >= remaining * (1 - 1e-12)
    h = jnp.where(last, remaining, s.h)
    h = jnp.where(running, h, 1.0)
    u1, e, solved, interior, matrix, inner = c.stages(s, h, running)
    scale = c.atol_n + c.rtol_n * jnp.maximum(jnp.abs(s.u), jnp.abs(u1))
    err = jnp.sqrt(jnp.mean((e / scale) ** 2, axis=0))
    finite = jnp.isfinite(err) & jnp.all(jnp.isfinite(u1), axis=0) & solved
    t1 = jnp.where(last, c.t_end, s.t + h)
    u1 = jnp.where(finite, u1, s.u)
    f1, dfdt1, jac1, good_end = _end_pass(c, s, t1, u1)
    ends = jnp.stack([s.u, h * s.f, u1, h * f1])  # (4, n, B), from which _hermite forms the samples
    err = _interior_check(c, s, u1, ends, interior, scale, err, finite)
    accept = running & finite & (err <= 1.0) & good_end

    # Samples inside (t, t1]. Slots with nothing to write go to distinct out-of-range rows
    # (dropped), so the indices are unique and the scatter's jvp is a plain scatter of the
    # tangents (with repeated indices JAX's jvp of a scatter passes over the whole buffer).
    idx, theta, inside = _sample_slots(c.t0, c.sample_dt, c.n_samples, k_max, s.next_sample, s.t, h, t1, accept)
    write = jnp.where(inside, idx, c.n_samples + 1 + jnp.arange(k_max)[:, None])
    h_new, inv_err = _next_step(c, s, h, err, finite, accept)

    status = jnp.where(accept & (t1 >= c.t_end), DONE, s.status)
    if c.event_b is not None:
        status = jnp.where(accept & c.event_b(u1, c.args), EVENT, status)
    status = jnp.where(running & ~accept & (h_new < c.h_min), FAILED, status)
    pick = lambda new, old: jnp.where(accept, new, old)  # noqa: E731
    new = _Lanes(
        t=pick(t1, s.t),
        u=pick(u1, s.u),
        f=pick(f1, s.f),
        dfdt=pick(dfdt1, s.dfdt),
        jac=pick(jac1, s.jac),
        # A last, shortened step keeps the step size it would otherwise have taken.
        h=jnp.where(running, jnp.where(accept & last, jnp.maximum(h_new, s.h), h_new), s.h),
        inv_err_prev=jnp.where(accept, inv_err, s.inv_err_prev),
        rejected_last=jnp.where(running, ~accept, s.rejected_last),
        next_sample=s.next_sample + jnp.sum(inside, axis=0).astype(jnp.int32),
        status=status,
        num_steps=s.num_steps + running.astype(jnp.int32),
        num_rejected=s.num_rejected + (running & ~accept).astype(jnp.int32),
        # the matrix in use, kept whether the step is accepted or not, and whether its Newton failed
        matrix=None if matrix is None else (*matrix, running & ~solved),
    )
    inner = jnp.zeros((c.n_inner, *u1.shape), u1.dtype) if inner is None else inner
    return new, (theta, ends), write, (accept, s.t, h, s.next_sample, inner)
