"""The fused loop: a whole batch of solves in one ``lax.while_loop`` whose body is one step
attempt for every running lane (:func:`wecjax.fused.step.attempt`), or a group of them in an
inner loop without a scatter, each lane with its own time, step size and controller state."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .linalg import check_support
from .solver import FusedSolver
from .stages import _Lanes, _step_functions, _tolerances
from .step import FAILED, RUNNING, StepContext, _hermite, attempt
from .structure import Structure
from .tableaus import inner_stages

__all__ = ["integrate_batch", "BatchedSolution"]


class BatchedSolution(eqx.Module):
    """Samples of a batch of solves on t0 + i sample_dt, i = 0..n_samples.

    ys: scaled states, shape (B, n_samples + 1, n), NaN where a lane never got (after a
    failure or its event); status: a :class:`wecjax.SimulationResult` code per lane,
    ``SUCCESSFUL`` (reached the end), ``SOLVER_FAILED`` (step budget, step size collapse or a
    non-finite state) or ``EVENT`` (the event fired); num_steps,
    num_rejected: per lane; h: the step size each lane would take next (carry it into the
    next call for a warm start). step_t, step_u: with ``trace_steps`` = N > 0, the end time
    and scaled state of each lane's first N accepted steps, (B, N) and (B, N, n), NaN past the
    last one (a diagnostic); None otherwise.
    """

    ys: jax.Array
    status: jax.Array
    num_steps: jax.Array
    num_rejected: jax.Array
    h: jax.Array
    step_t: jax.Array | None = None
    step_u: jax.Array | None = None
    record: tuple | None = None


def integrate_batch(
    rhs,
    args,
    u0,
    t0,
    sample_dt: float,
    n_samples: int,
    integrator: FusedSolver,
    *,
    rtol: float,
    atol: float,
    pcoeff: float = 0.2,
    icoeff: float = 0.4,
    h0=None,
    event=None,
    max_steps: int | None = None,
    structure: Structure = Structure(),
    trace_steps: int = 0,
    record_steps: int = 0,
) -> BatchedSolution:
    """Integrate a batch of ODEs du/dt = rhs(t, u, args_b) from t0 and sample them.

    Use it for many independent solves of one small stiff system (tens of states). Its cost is
    one loop iteration per step attempt of the slowest lane, each a few kernels over all lanes.
    Differentiable in forward mode, or with ``integrator.differentiation=Reverse()`` in reverse
    mode (in ``u0``, ``args`` and whatever ``rhs`` closes over). The step sizes and iteration
    matrices are held fixed under differentiation, as diffrax's controller holds its step sizes,
    so a tangent is the derivative of the discrete solution along its step sequence.

    Arguments:
        rhs: per-lane right-hand side ``rhs(t, u, args) -> du/dt`` on flat (scaled) states.
        args: per-lane arguments, every leaf with the batch as its leading axis.
        u0: initial states, shape (B, n); t0: start time [s] (scalar, may be traced).
        sample_dt, n_samples: the samples are at t0 + i sample_dt, i = 0..n_samples; the
            solve ends at t0 + n_samples sample_dt.
        rtol, atol, pcoeff, icoeff: tolerances (RMS norm) and controller coefficients, with
            the meaning they have in diffrax's ``PIDController``.
        h0: per-lane initial step sizes (B,), e.g. the ``h`` of a previous call.
        event: optional ``event(u, args) -> bool``; a lane stops with status ``SimulationResult.EVENT`` at the
            first accepted step where it is true.
        max_steps: loop iterations (step attempts of the slowest lane) before giving up;
            default ``integrator.max_steps``.
        structure: what is known of the rhs's Jacobian (:class:`Structure`); the solver uses
            the parts its settings ask for.
        trace_steps: with N > 0, ``BatchedSolution.step_t``/``step_u`` hold each lane's first N
            accepted steps (a diagnostic; forward differentiation only).
        record_steps: with N > 0, ``BatchedSolution.record`` holds what a replay of each lane's
            first N accepted steps needs (the start time, h and next sample index of each,
            (N, B); its end state (N, B, n); its implicit stages before the last, (N, B, S, n));
            the reverse pass uses it.
    """
    low = structure.low_rank if integrator.uses_newton and integrator.newton.valves is not None else None
    if low is not None:
        low = low._replace(support=check_support(low.support, jnp.shape(u0)[-1]))
    used = Structure(low, structure.linear_block if integrator.linear_block else None, structure.jacobian if integrator.model_jacobian else None)
    if jnp.ndim(u0) != 2:
        raise ValueError(f"u0 must have shape (batch, n_states), got {jnp.shape(u0)}")
    if not (n_samples >= 1 and sample_dt > 0 and rtol > 0 and atol > 0):
        raise ValueError("need n_samples >= 1 and positive sample_dt, rtol and atol")
    if integrator.reverse:
        if trace_steps or record_steps:
            raise ValueError("trace_steps and record_steps need differentiation=Forward()")
        from .adjoint import _reverse_integrate

        return _reverse_integrate(
            rhs,
            args,
            u0,
            t0,
            sample_dt,
            n_samples,
            integrator,
            rtol=rtol,
            atol=atol,
            pcoeff=pcoeff,
            icoeff=icoeff,
            h0=h0,
            event=event,
            max_steps=max_steps,
            structure=used,
        )
    c = _context(rhs, args, u0, t0, sample_dt, n_samples, integrator, rtol, atol, pcoeff, icoeff, event, used)
    batch, n = u0.shape
    lanes = _initial_lanes(c, u0, h0)
    # Samples never reached (after a failure or an event) stay NaN, so they cannot pass for data.
    buf = jnp.full((batch, n_samples + 1, n), jnp.nan, u0.dtype).at[:, 0].set(u0)
    budget = integrator.max_steps if max_steps is None else max_steps
    group = 0 if trace_steps else integrator.batching.steps_per_write  # a trace records step by step

    def cond(carry):
        lanes, _, it = carry[:3]
        return jnp.any(lanes.status == RUNNING) & (it < budget)

    def body(carry):
        lanes, buf, it, trace, rec = carry
        if group:
            new, buf, it, rec = _grouped_attempts(c, lanes, buf, it, rec, group, budget, record_steps)
        else:
            new, buf, it, rec = _one_attempt(c, lanes, buf, it, rec, record_steps)
        if trace_steps:
            trace = _trace(trace, lanes, new, trace_steps)
        return new, buf, it, trace, rec

    dtype = u0.dtype
    trace = (jnp.full((batch, trace_steps), jnp.nan, dtype), jnp.full((batch, trace_steps, n), jnp.nan, dtype)) if trace_steps else None
    rec = _empty_record(record_steps, batch, c.n_inner, n, dtype) if record_steps else None
    lanes, buf, _, trace, rec = jax.lax.while_loop(cond, body, (lanes, buf, jnp.zeros((), jnp.int32), trace, rec))
    status = jnp.where(lanes.status == RUNNING, FAILED, lanes.status)
    step_t, step_u = trace if trace_steps else (None, None)
    return BatchedSolution(
        ys=buf, status=status, num_steps=lanes.num_steps, num_rejected=lanes.num_rejected, h=lanes.h, step_t=step_t, step_u=step_u, record=rec
    )


def _context(rhs, args, u0, t0, sample_dt, n_samples, integrator: FusedSolver, rtol, atol, pcoeff, icoeff, event, structure: Structure) -> StepContext:
    """The :class:`~wecjax.fused.step.StepContext` of a solve: its per-lane functions on
    ``args`` and its grid."""
    n = u0.shape[1]
    f_b, fj_b, kappa_b, stages, initial_matrix = _step_functions(rhs, args, n, integrator, rtol, atol, structure, u0.dtype)
    rtol_n, atol_n = _tolerances(integrator, rtol, atol, n)  # the error norm's, per state if asked
    k_max = integrator.max_samples_per_step
    return StepContext(
        integrator=integrator,
        args=args,
        f_b=f_b,
        fj_b=fj_b,
        kappa_b=kappa_b,
        stages=stages,
        initial_matrix=initial_matrix,
        event_b=None if event is None else jax.vmap(event, in_axes=(1, 0)),
        t0=t0,
        t_end=t0 + n_samples * sample_dt,
        sample_dt=sample_dt,
        n_samples=n_samples,
        h_max=(k_max - 1) * sample_dt * (1 - 1e-9),
        h_min=1e-12 * n_samples * sample_dt,
        pcoeff=pcoeff,
        icoeff=icoeff,
        rtol_n=rtol_n,
        atol_n=atol_n,
        n_inner=inner_stages(integrator.method),
    )


def _initial_lanes(c: StepContext, u0, h0) -> _Lanes:
    """Every lane at t0: the start pass's values and the first step size (``h0`` or the
    controller's ``first_step``, capped as every step is)."""
    batch = u0.shape[0]
    dtype = u0.dtype
    t_init = jnp.full((batch,), c.t0, dtype)
    u_init = u0.T
    f0, (dfdt0, jac0) = c.fj_b(t_init, u_init, c.args)
    h_init = jnp.full((batch,), c.integrator.controller.first_step, dtype) if h0 is None else jnp.minimum(jnp.asarray(h0, dtype), c.h_max)
    lanes = _Lanes(
        t=t_init,
        u=u_init,
        f=f0,
        dfdt=dfdt0,
        jac=jac0,
        h=jax.lax.stop_gradient(h_init),
        inv_err_prev=jnp.ones((batch,), dtype),
        rejected_last=jnp.zeros((batch,), bool),
        next_sample=jnp.ones((batch,), jnp.int32),
        status=jnp.full((batch,), RUNNING, jnp.int32),
        num_steps=jnp.zeros((batch,), jnp.int32),
        num_rejected=jnp.zeros((batch,), jnp.int32),
    )
    return eqx.tree_at(lambda s: s.matrix, lanes, c.initial_matrix(lanes), is_leaf=lambda x: x is None)


def _write_samples(buf, vals, write):
    """The samples ``vals`` (K, n, B) into rows ``write`` (K, B) of the sample buffer (B, N, n);
    rows past the grid are dropped."""
    lane_index = jnp.arange(buf.shape[0])[:, None]
    return buf.at[lane_index, write.T].set(jnp.transpose(vals, (2, 0, 1)), mode="drop", unique_indices=True)


def _empty_record(record_steps: int, batch: int, n_inner: int, n: int, dtype):
    return (
        jnp.zeros((record_steps, batch), dtype),
        jnp.ones((record_steps, batch), dtype),
        jnp.zeros((record_steps, batch), jnp.int32),
        jnp.zeros((record_steps, batch, n), dtype),
        jnp.zeros((record_steps, batch, n_inner, n), dtype),
    )


def _put_record(rec, lanes: _Lanes, accepted, t, h, nxt, inner, u, record_steps: int):
    """The accepted attempts among (G, B) ones (with u (G, n, B) their end states, inner
    (G, S, n, B) their inner stages) into the record, each lane at its count of accepted steps."""
    lane_index = jnp.arange(lanes.t.shape[0])
    count = (lanes.num_steps - lanes.num_rejected)[None] + jnp.cumsum(accepted, axis=0) - 1
    slot = jnp.where(accepted, count, record_steps)
    at = lambda a, x: a.at[slot, lane_index[None]].set(x, mode="drop")  # noqa: E731
    return (at(rec[0], t), at(rec[1], h), at(rec[2], nxt), at(rec[3], jnp.swapaxes(u, 1, 2)), at(rec[4], jnp.transpose(inner, (0, 3, 1, 2))))


def _one_attempt(c: StepContext, lanes: _Lanes, buf, it, rec, record_steps: int):
    """One step attempt and its samples' scatter: the loop body without grouping."""
    new, (theta, ends), write, (acc, t_a, h_a, nxt_a, z_a) = attempt(c, lanes)
    if record_steps:
        rec = _put_record(rec, lanes, acc[None], t_a[None], h_a[None], nxt_a[None], z_a[None], ends[2][None], record_steps)
    return new, _write_samples(buf, _hermite(theta, ends), write), it + 1, rec


def _grouped_attempts(c: StepContext, lanes: _Lanes, buf, it, rec, group: int, budget, record_steps: int):
    """``group`` step attempts in an inner loop without a scatter (the ends of their steps and
    their sample positions kept in small buffers by dynamic_update_slice), then the samples of
    all of them at once and one scatter: a loop body free of scatters can be compiled by XLA's
    CPU backend as one kernel, and the samples are formed outside it by a few wide loops."""
    k_max = c.integrator.max_samples_per_step
    batch, n, dtype = lanes.t.shape[0], lanes.u.shape[0], lanes.u.dtype
    drop = c.n_samples + 1 + jnp.arange(group * k_max).reshape(group, k_max, 1)
    # the attempts' (accepted, t, h, next sample, inner stages) for the record
    attempts = (
        jnp.zeros((group, batch), bool),
        jnp.zeros((group, batch), dtype),
        jnp.ones((group, batch), dtype),
        jnp.zeros((group, batch), jnp.int32),
        jnp.zeros((group, c.n_inner, n, batch), dtype),
    )
    init = (
        lanes,
        jnp.zeros((), jnp.int32),
        it,
        jnp.zeros((group, k_max, 1, batch), dtype),
        jnp.zeros((group, 4, n, batch), dtype),
        jnp.broadcast_to(drop, (group, k_max, batch)).astype(jnp.int32),
        attempts if record_steps else None,
    )

    def inner_cond(carry):
        s, j, i = carry[:3]
        return (j < group) & jnp.any(s.status == RUNNING) & (i < budget)

    def inner_body(carry):
        s, j, i, thetas, ends, ws, attempts = carry
        s_new, (theta, e), w, one = attempt(c, s)
        w = jnp.where(w <= c.n_samples, w, drop[j])
        put = lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x, j, 0)  # noqa: E731
        if attempts is not None:
            attempts = tuple(put(a, x) for a, x in zip(attempts, one))
        return s_new, j + 1, i + 1, put(thetas, theta), put(ends, e), put(ws, w.astype(jnp.int32)), attempts

    new, _, it, thetas, ends, ws, attempts = jax.lax.while_loop(inner_cond, inner_body, init)
    if record_steps:
        # attempts past the loop's exit keep accepted = False (the buffers start so)
        rec = _put_record(rec, lanes, *attempts, ends[:, 2], record_steps)
    vals = _hermite(thetas, ends)
    return new, _write_samples(buf, vals.reshape(group * k_max, n, batch), ws.reshape(group * k_max, batch)), it, rec


def _trace(trace, lanes: _Lanes, new: _Lanes, trace_steps: int):
    """Accepted steps are those whose time moved; each lane writes at its count of them."""
    lane_index = jnp.arange(lanes.t.shape[0])
    moved = new.t != lanes.t
    slot = jnp.where(moved, lanes.num_steps - lanes.num_rejected, trace_steps)
    return trace[0].at[lane_index, slot].set(new.t, mode="drop"), trace[1].at[lane_index, slot].set(new.u.T, mode="drop")
