"""The fused loop: a whole batch of solves in one ``lax.while_loop`` whose body is one step
attempt for every running lane, each lane with its own time, step size and controller state,
writing its samples on a uniform grid by cubic Hermite interpolation."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .linalg import _check_support
from .solver import FusedSolver
from .structure import Structure
from .stages import _Lanes, _checks_samples, _step_functions, _tolerances
from .tableaus import inner_stages

__all__ = ["integrate_batch", "BatchedSolution", "DONE", "FAILED", "EVENT"]

# Lane status codes (BatchedSolution.status).
RUNNING, DONE, FAILED, EVENT = 0, 1, 2, 3


class BatchedSolution(eqx.Module):
    """Samples of a batch of solves on t0 + i sample_dt, i = 0..n_samples.

    ys: scaled states, shape (B, n_samples + 1, n), NaN where a lane never got (after a
    failure or its event); status: 1 reached the end, 2 failed
    (step budget or step size collapse or non-finite state), 3 the event fired; num_steps,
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
        event: optional ``event(u, args) -> bool``; a lane stops with status ``EVENT`` at the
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
    low_rank_jacobian = None if low is None else low.jacobian
    low_rank_switches = None if low is None else low.switches
    low_rank_balance = None if low is None else low.balance
    low_rank_support = None if low is None else low.support
    linear_block = structure.linear_block if integrator.linear_block else None
    jacobian = structure.jacobian if integrator.model_jacobian else None
    if jnp.ndim(u0) != 2:
        raise ValueError(f"u0 must have shape (batch, n_states), got {jnp.shape(u0)}")
    if not (n_samples >= 1 and sample_dt > 0 and rtol > 0 and atol > 0):
        raise ValueError("need n_samples >= 1 and positive sample_dt, rtol and atol")
    batch, n = u0.shape
    if integrator.reverse:
        if trace_steps or record_steps:
            raise ValueError("trace_steps and record_steps need FusedSolver(differentiation='forward')")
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
            low_rank_jacobian=low_rank_jacobian,
            low_rank_switches=low_rank_switches,
            linear_block=linear_block,
            low_rank_support=low_rank_support,
            jacobian=jacobian,
            low_rank_balance=low_rank_balance,
        )
    ctrl = integrator.controller
    k_max = integrator.max_samples_per_step
    t_end = t0 + n_samples * sample_dt
    h_max = (k_max - 1) * sample_dt * (1 - 1e-9)
    h_min = 1e-12 * n_samples * sample_dt
    order = float(integrator.order)
    dtype = u0.dtype
    sample_offsets = jnp.arange(k_max)[:, None]
    n_inner = inner_stages(integrator.method)

    rtol_n, atol_n = _tolerances(integrator, rtol, atol, n)  # the error norm's, per state if asked
    f_b, fj_b, kappa_b, stages, initial_matrix = _step_functions(
        rhs,
        args,
        n,
        integrator,
        rtol,
        atol,
        low_rank_jacobian,
        low_rank_switches,
        linear_block,
        dtype,
        _check_support(low_rank_support, n),
        jacobian,
        low_rank_balance,
    )
    event_b = None if event is None else jax.vmap(event, in_axes=(1, 0))

    t_init = jnp.full((batch,), t0, dtype)
    u_init = u0.T
    f0, (dfdt0, jac0) = fj_b(t_init, u_init, args)
    h_init = jnp.full((batch,), integrator.controller.first_step, dtype) if h0 is None else jnp.minimum(jnp.asarray(h0, dtype), h_max)
    h_init = jax.lax.stop_gradient(h_init)
    lanes = _Lanes(
        t=t_init,
        u=u_init,
        f=f0,
        dfdt=dfdt0,
        jac=jac0,
        h=h_init,
        inv_err_prev=jnp.ones((batch,), dtype),
        rejected_last=jnp.zeros((batch,), bool),
        next_sample=jnp.ones((batch,), jnp.int32),
        status=jnp.zeros((batch,), jnp.int32),
        num_steps=jnp.zeros((batch,), jnp.int32),
        num_rejected=jnp.zeros((batch,), jnp.int32),
    )
    lanes = eqx.tree_at(lambda s: s.matrix, lanes, initial_matrix(lanes), is_leaf=lambda x: x is None)
    # Samples never reached (after a failure or an event) stay NaN, so they cannot pass for data.
    buf = jnp.full((batch, n_samples + 1, n), jnp.nan, dtype).at[:, 0].set(u0)
    lane_index = jnp.arange(batch)[:, None]

    def step(s: _Lanes):
        running = s.status == RUNNING
        remaining = t_end - s.t
        last = s.h >= remaining * (1 - 1e-12)
        h = jnp.where(last, remaining, s.h)
        h = jnp.where(running, h, 1.0)  # finished lanes compute on a harmless step
        u1, e, solved, interior, matrix, inner = stages(s, h, running)
        scale = atol_n + rtol_n * jnp.maximum(jnp.abs(s.u), jnp.abs(u1))
        err = jnp.sqrt(jnp.mean((e / scale) ** 2, axis=0))
        finite = jnp.isfinite(err) & jnp.all(jnp.isfinite(u1), axis=0) & solved
        t1 = jnp.where(last, t_end, s.t + h)
        u1 = jnp.where(finite, u1, s.u)
        # The next step's start values, which are also this step's end values for the dense output.
        if integrator.matrix_reuse is None:
            f1, (dfdt1, jac1) = fj_b(t1, u1, args)
            good_end = jnp.all(jnp.isfinite(f1), axis=0) & jnp.all(jnp.isfinite(jac1), axis=(0, 1))
        else:
            # A kept matrix: the Jacobian is formed when a matrix is (esdirk_stages), so s.jac and
            # s.dfdt stay those of the solve's start, unused after it. (A non-finite Jacobian then
            # fails the Newton iteration of every attempt from that state, and the lane fails.)
            f1, dfdt1, jac1 = f_b(t1, u1, args), s.dfdt, s.jac
            good_end = jnp.all(jnp.isfinite(f1), axis=0)
        # The step's ends (4, n, B), from which `hermite` forms its samples.
        ends = jnp.stack([s.u, h * s.f, u1, h * f1])
        if _checks_samples(integrator) and interior is not None and kappa_b is not None:
            # A step across a switch: its interpolant must also match its interior stage.
            sw0, sw1 = kappa_b(s.u, args)[1], kappa_b(u1, args)[1]
            if sw0 is not None:
                switched = jnp.any((sw0 > 0) != (sw1 > 0), axis=0)
                c_mid, z_mid = interior
                mid = _hermite(jnp.full((1, 1, batch), c_mid, dtype), ends)[0]
                err_mid = jnp.sqrt(jnp.mean(((mid - z_mid) / scale) ** 2, axis=0))
                err = jnp.where(switched & finite, jnp.maximum(err, err_mid), err)
        accept = running & finite & (err <= 1.0) & good_end

        # Samples inside (t, t1]: cubic Hermite on (u0, f0, u1, f1); (K, B) then (K, n, B).
        idx, theta, inside = _sample_slots(t0, sample_dt, n_samples, k_max, s.next_sample, s.t, h, t1, accept)
        # Slots with nothing to write go to distinct out-of-range rows (dropped), so the indices
        # are unique, and the scatter's jvp is a plain scatter of the tangents (with repeated
        # indices JAX's jvp of a scatter costs several passes over the whole buffer per step).
        write = jnp.where(inside, idx, n_samples + 1 + sample_offsets)

        # Step size: diffrax's PID controller (pcoeff, icoeff; dcoeff = 0), same clipping.
        # The step sizes are held fixed under differentiation, as diffrax's controller does.
        inv_err = jax.lax.stop_gradient(jnp.where(finite, 1.0 / jnp.maximum(err, 1e-10), 0.0))
        fac = ctrl.safety * inv_err ** ((pcoeff + icoeff) / order) * s.inv_err_prev ** (-pcoeff / order)
        fac = jnp.clip(fac, jnp.where(accept, ctrl.factor_min_accepted, ctrl.factor_min), jnp.where(accept, ctrl.factor_max, ctrl.safety))
        fac = jnp.where(finite, fac, ctrl.factor_min)
        # After a rejection, the next accepted step may not grow (Hairer & Wanner's RODAS rule).
        fac = jnp.where(accept & s.rejected_last, jnp.minimum(fac, 1.0), fac)
        h_new = jnp.minimum(h * fac, h_max)

        status = jnp.where(accept & (t1 >= t_end), DONE, s.status)
        if event_b is not None:
            status = jnp.where(accept & event_b(u1, args), EVENT, status)
        status = jnp.where(running & ~accept & (h_new < h_min), FAILED, status)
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
        inner = jnp.zeros((n_inner, n, batch), dtype) if inner is None else inner
        return new, (theta, ends), write, (accept, s.t, h, s.next_sample, inner)

    budget = integrator.max_steps if max_steps is None else max_steps

    def cond(carry):
        lanes, _, it = carry[:3]
        return jnp.any(lanes.status == RUNNING) & (it < budget)

    def write_samples(buf, vals, write):
        return buf.at[lane_index, write.T].set(jnp.transpose(vals, (2, 0, 1)), mode="drop", unique_indices=True)

    group = 0 if trace_steps else integrator.batching.steps_per_write  # a trace records step by step

    def put_record(rec, lanes, accepted, t, h, nxt, inner, u):
        """The accepted attempts among (G, B) ones (with u (G, n, B) their end states, inner
        (G, S, n, B) their inner stages) into the record, each lane at its count of accepted steps."""
        count = (lanes.num_steps - lanes.num_rejected)[None] + jnp.cumsum(accepted, axis=0) - 1
        slot = jnp.where(accepted, count, record_steps)
        at = lambda a, x: a.at[slot, lane_index[:, 0][None]].set(x, mode="drop")  # noqa: E731
        return (at(rec[0], t), at(rec[1], h), at(rec[2], nxt), at(rec[3], jnp.swapaxes(u, 1, 2)), at(rec[4], jnp.transpose(inner, (0, 3, 1, 2))))

    def body(carry):
        lanes, buf, it, trace, rec = carry
        if not group:
            new, (theta, ends), write, (acc, t_a, h_a, nxt_a, z_a) = step(lanes)
            if record_steps:
                rec = put_record(rec, lanes, acc[None], t_a[None], h_a[None], nxt_a[None], z_a[None], ends[2][None])
            buf = write_samples(buf, _hermite(theta, ends), write)
            it = it + 1
        else:
            # `group` step attempts in an inner loop without a scatter (the ends of their steps and
            # their sample positions are kept in small buffers by dynamic_update_slice), then the
            # samples of all of them at once and one scatter: a loop body free of scatters can be
            # compiled by XLA's CPU backend as one kernel (the small-while-loop hoisting), and the
            # samples are formed outside it by a few wide loops over the whole group (under
            # forward mode, with 7 tangents, forming them step by step inside the loop cost more
            # than a quarter of a design gradient).
            drop = n_samples + 1 + jnp.arange(group * k_max).reshape(group, k_max, 1)
            init = (
                lanes,
                jnp.zeros((), jnp.int32),
                it,
                jnp.zeros((group, k_max, 1, batch), dtype),
                jnp.zeros((group, 4, n, batch), dtype),
                jnp.broadcast_to(drop, (group, k_max, batch)).astype(jnp.int32),
                # the attempts' (accepted, t, h, next sample, inner stages) for the record
                (
                    jnp.zeros((group, batch), bool),
                    jnp.zeros((group, batch), dtype),
                    jnp.ones((group, batch), dtype),
                    jnp.zeros((group, batch), jnp.int32),
                    jnp.zeros((group, n_inner, n, batch), dtype),
                )
                if record_steps
                else None,
            )

            def inner_cond(c):
                s, j, i = c[:3]
                return (j < group) & jnp.any(s.status == RUNNING) & (i < budget)

            def inner_body(c):
                s, j, i, thetas, ends, ws, attempts = c
                s_new, (theta, e), w, attempt = step(s)
                w = jnp.where(w <= n_samples, w, drop[j])
                put = lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x, j, 0)  # noqa: E731
                if attempts is not None:
                    attempts = tuple(put(a, x) for a, x in zip(attempts, attempt))
                return s_new, j + 1, i + 1, put(thetas, theta), put(ends, e), put(ws, w.astype(jnp.int32)), attempts

            new, _, it, thetas, ends, ws, attempts = jax.lax.while_loop(inner_cond, inner_body, init)
            if record_steps:
                # attempts past the loop's exit keep accepted = False (the buffers start so)
                rec = put_record(rec, lanes, *attempts, ends[:, 2])
            vals = _hermite(thetas, ends)
            buf = write_samples(buf, vals.reshape(group * k_max, n, batch), ws.reshape(group * k_max, batch))
        if trace_steps:
            # Accepted steps are those whose time moved; each lane writes at its count of them.
            moved = new.t != lanes.t
            slot = jnp.where(moved, lanes.num_steps - lanes.num_rejected, trace_steps)
            trace = (trace[0].at[lane_index[:, 0], slot].set(new.t, mode="drop"), trace[1].at[lane_index[:, 0], slot].set(new.u.T, mode="drop"))
        return new, buf, it, trace, rec

    trace = (jnp.full((batch, trace_steps), jnp.nan, dtype), jnp.full((batch, trace_steps, n), jnp.nan, dtype)) if trace_steps else None
    rec = (
        (
            jnp.zeros((record_steps, batch), dtype),
            jnp.ones((record_steps, batch), dtype),
            jnp.zeros((record_steps, batch), jnp.int32),
            jnp.zeros((record_steps, batch, n), dtype),
            jnp.zeros((record_steps, batch, n_inner, n), dtype),
        )
        if record_steps
        else None
    )
    lanes, buf, _, trace, rec = jax.lax.while_loop(cond, body, (lanes, buf, jnp.zeros((), jnp.int32), trace, rec))
    status = jnp.where(lanes.status == RUNNING, FAILED, lanes.status)
    step_t, step_u = trace if trace_steps else (None, None)
    return BatchedSolution(
        ys=buf, status=status, num_steps=lanes.num_steps, num_rejected=lanes.num_rejected, h=lanes.h, step_t=step_t, step_u=step_u, record=rec
    )
