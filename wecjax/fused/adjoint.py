"""Reverse mode through the fused loop: a discrete adjoint over the recorded accepted steps.

``lax.while_loop`` has no transpose, so the forward pass records the start (t, h, next sample),
implicit stages and end state of every accepted step of every lane; the backward pass replays the
accepted steps from the last to the first, each from its start with the same h and iteration
matrix and its stages taken from the record (no Newton iterations: the last stage of these
stiffly accurate methods is the recorded end), and takes the VJP of (its end state, the samples it
wrote). An implicit stage's cotangent is the transpose of its staggered iterations
(:mod:`wecjax.fused.sensitivity`), so the gradient is the transpose of forward mode's tangent map
along the same steps.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .loop import BatchedSolution, integrate_batch
from .solver import BalancedValves, Forward, FusedSolver
from .stages import _Lanes, _step_functions
from .step import _hermite, _sample_slots
from .structure import LowRank, Structure


class _ReverseStatic(NamedTuple):
    """What the reverse-mode solve holds fixed: the closure-converted functions (their hoisted
    arrays are explicit arguments of :func:`_reverse_solve`) and the settings."""

    rhs: object
    event: object
    low_rank_jacobian: object
    low_rank_switches: object
    linear_block: object  # a LinearBlock with columns=None, or None
    sample_dt: float
    n_samples: int
    integrator: FusedSolver
    rtol: float
    atol: float
    pcoeff: float
    icoeff: float
    max_steps: int | None
    record_steps: int
    low_rank_support: tuple | None
    jacobian: object
    low_rank_balance: object


def _bind(static: _ReverseStatic, rhs_k, hooks_k, cols):
    """The functions of ``static`` with their hoisted arrays put back: (rhs, (event, low-rank
    Jacobian, switches, hand-formed Jacobian, balance), linear block), ``hooks_k`` the hooks'
    arrays in that order."""

    def with_consts(fn, consts):
        return None if fn is None else (lambda *xs: fn(*xs, *consts))

    block = None if static.linear_block is None else static.linear_block._replace(columns=cols)
    hooks = (static.event, static.low_rank_jacobian, static.low_rank_switches, static.jacobian, static.low_rank_balance)
    return with_consts(static.rhs, rhs_k), tuple(map(with_consts, hooks, hooks_k)), block


def _forward_solve(static: _ReverseStatic, u0, t0, h0, rhs_k, args, hooks_k, cols, record_steps: int):
    rhs, (event, lr, sw, jac, bl), block = _bind(static, rhs_k, hooks_k, cols)
    forward = dataclasses.replace(static.integrator, differentiation=Forward())
    return integrate_batch(
        rhs,
        args,
        u0,
        t0,
        static.sample_dt,
        static.n_samples,
        forward,
        rtol=static.rtol,
        atol=static.atol,
        pcoeff=static.pcoeff,
        icoeff=static.icoeff,
        h0=h0,
        event=event,
        max_steps=static.max_steps,
        structure=Structure(None if lr is None else LowRank(lr, sw, bl, static.low_rank_support), block, jac),
        record_steps=record_steps,
    )


def _outputs(sol: BatchedSolution):
    return sol.ys, sol.status, sol.num_steps, sol.num_rejected, sol.h


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _reverse_solve(static, u0, t0, h0, rhs_k, args, hooks_k, cols):
    """:func:`integrate_batch` as a function of arrays only, with a custom VJP: the forward pass
    records every accepted step (its start and end), and the backward pass replays the steps in reverse,
    differentiating each (:func:`_reverse_bwd`)."""
    return _outputs(_forward_solve(static, u0, t0, h0, rhs_k, args, hooks_k, cols, 0))


def _reverse_fwd(static, u0, t0, h0, rhs_k, args, hooks_k, cols):
    value = lambda tree: jax.tree_util.tree_map(lambda p: p.value, tree)  # noqa: E731
    perturbed = lambda tree: any(p.perturbed for p in jax.tree_util.tree_leaves(tree))  # noqa: E731
    vals = [value(x) for x in (u0, t0, h0, rhs_k, args, hooks_k, cols)]
    sol = _forward_solve(static, *vals, static.record_steps)
    # which of (u0, rhs_k, args) need cotangents, as pytree structure (residuals are arrays only)
    need = tuple(() if perturbed(x) else None for x in (u0, rhs_k, args))
    return _outputs(sol), (vals, sol.record, sol.num_steps - sol.num_rejected, need)


def _zero_cotangent(x):
    x = jnp.asarray(x)
    return jnp.zeros_like(x) if jnp.issubdtype(x.dtype, jnp.inexact) else np.zeros(x.shape, jax.dtypes.float0)


def _reverse_bwd(static: _ReverseStatic, res, cts):
    """The discrete adjoint. With lam the cotangent of a lane's state at the end of its current
    step, for its accepted steps from the last to the first: replay the step from its recorded
    start (same h, the Newton matrix from the start's Jacobian, the recorded stages: the last
    is the recorded end, Kvaerno's methods being stiffly accurate, so no Newton iterations), take
    the VJP of (step end, the samples it wrote) on (lam, the samples' cotangents), and carry
    lam to the step's start and the rest to the arrays the rhs closes over. Each stage's
    cotangent goes through its staggered iterations linearised at the recorded stage, as forward
    mode's tangent is at the converged one. The step sizes and
    iteration matrices are held fixed, as under forward mode, so this is the transpose of the
    forward-mode tangent map (an implicit stage's cotangent by the transpose of its staggered
    iterations, :func:`staggered_newton`)."""
    (u0, t0, h0, rhs_k, args, hooks_k, cols), (rec_t, rec_h, rec_next, rec_u, rec_z), count, need = res
    ys_bar = cts[0]
    batch, n = u0.shape
    dtype = u0.dtype
    integ = static.integrator
    if isinstance(ys_bar, jax.custom_derivatives.SymbolicZero):
        ys_bar = jnp.zeros((batch, static.n_samples + 1, n), dtype)
    _, (_, lr, sw, jac, bl), block = _bind(static, rhs_k, hooks_k, cols)
    structure = Structure(None if lr is None else LowRank(lr, sw, bl, static.low_rank_support), block, jac)
    k_max = integ.max_samples_per_step
    lanes_idx = jnp.arange(batch)
    t_end = t0 + static.n_samples * static.sample_dt
    want_u0, want_k, want_args = (x is not None for x in need)
    cap = static.record_steps

    def replay(u, rk, a, t, h, nxt, active, known):
        rhs = lambda tt, uu, aa: static.rhs(tt, uu, aa, *rk)  # noqa: E731
        f_b, fj_b, _, stages, _ = _step_functions(rhs, a, n, integ, static.rtol, static.atol, structure, dtype)
        f0 = f_b(t, u, a)
        _, (dfdt0, jac0) = fj_b(t, jax.lax.stop_gradient(u), a)
        zeros = jnp.zeros((batch,), dtype)
        s = _Lanes(
            t=t, u=u, f=f0, dfdt=dfdt0, jac=jac0, h=h, inv_err_prev=zeros, rejected_last=zeros, next_sample=nxt, status=nxt, num_steps=nxt, num_rejected=nxt
        )
        u1 = stages(s, h, active, known)[0]
        last = h >= (t_end - t) * (1 - 1e-12)
        t1 = jnp.where(last, t_end, t + h)
        f1 = f_b(t1, u1, a)
        ends = jnp.stack([u, h * f0, u1, h * f1])
        idx, theta, inside = _sample_slots(t0, static.sample_dt, static.n_samples, k_max, nxt, t, h, t1, active)
        return (u1, _hermite(theta, ends)), (idx, inside)

    # A lane past its first step (in reverse) or without steps replays a harmless step from the
    # solve's start, with zero cotangents.
    u_safe = u0.T
    h_safe = jnp.full((batch,), integ.controller.first_step, dtype)

    def body(c):
        k, lam, rk_bar, a_bar = c
        active = k < count
        t = jnp.where(active, rec_t[k], t0)
        h = jnp.where(active, rec_h[k], h_safe)
        nxt = jnp.where(active, rec_next[k], 1)
        # The record holds each step's end; its start is the end of the step before (u0 for the first).
        u = jnp.where((active & (k > 0))[None], rec_u[jnp.maximum(k - 1, 0)].T, u_safe)
        end = jnp.where(active[None], rec_u[k].T, u_safe)
        inner = jnp.where(active[None, None], jnp.transpose(rec_z[k], (1, 2, 0)), u_safe[None])  # (S, n, B)
        known = (*(inner[j] for j in range(inner.shape[0])), end)
        primals = [u] + ([rhs_k] if want_k else []) + ([args] if want_args else [])

        def fn(*xs):
            xs = list(xs)
            uu = xs.pop(0)
            rk = xs.pop(0) if want_k else rhs_k
            a = xs.pop(0) if want_args else args
            return replay(uu, rk, a, t, h, nxt, active, known)

        (u1, smp), vjp_fn, (idx, inside) = jax.vjp(fn, *primals, has_aux=True)
        got = ys_bar[lanes_idx[None], jnp.minimum(idx, static.n_samples)]  # (K, B, n)
        smp_bar = jnp.where(inside[:, None], jnp.swapaxes(got, 1, 2), 0.0)
        bars = list(vjp_fn((jnp.where(active[None], lam, 0.0), smp_bar)))
        u_bar = bars.pop(0)
        lam = jnp.where(active[None], u_bar, lam)
        if want_k:
            rk_bar = jax.tree_util.tree_map(jnp.add, rk_bar, bars.pop(0))
        if want_args:
            a_bar = jax.tree_util.tree_map(jnp.add, a_bar, bars.pop(0))
        return k - 1, lam, rk_bar, a_bar

    zeros_like = lambda tree: jax.tree_util.tree_map(jnp.zeros_like, tree)  # noqa: E731
    init = (jnp.minimum(jnp.max(count), cap) - 1, jnp.zeros((n, batch), dtype), zeros_like(rhs_k) if want_k else None, zeros_like(args) if want_args else None)
    _, lam, rk_bar, a_bar = jax.lax.while_loop(lambda c: c[0] >= 0, body, init)
    # More accepted steps than the record holds: the gradient is unknown, and says so.
    poison = jnp.where(jnp.any(count > cap), jnp.nan, 0.0)
    u0_bar = (lam.T + ys_bar[:, 0] + poison) if want_u0 else _zero_cotangent(u0)
    rk_bar = jax.tree_util.tree_map(lambda x: x + poison, rk_bar) if want_k else jax.tree_util.tree_map(_zero_cotangent, rhs_k)
    a_bar = jax.tree_util.tree_map(lambda x: x + poison, a_bar) if want_args else jax.tree_util.tree_map(_zero_cotangent, args)
    zero = lambda tree: jax.tree_util.tree_map(_zero_cotangent, tree)  # noqa: E731
    return u0_bar, zero(t0), zero(h0), rk_bar, a_bar, zero(hooks_k), zero(cols)


_reverse_solve.defvjp(_reverse_fwd, _reverse_bwd, symbolic_zeros=True)


def _reverse_integrate(
    rhs,
    args,
    u0,
    t0,
    sample_dt,
    n_samples,
    integrator,
    *,
    rtol,
    atol,
    pcoeff,
    icoeff,
    h0,
    event,
    max_steps,
    structure: Structure,
) -> BatchedSolution:
    """:func:`integrate_batch` differentiable in reverse mode (``differentiation=Reverse()``),
    with the parts of ``structure`` the solver uses."""
    low = structure.low_rank
    low_rank_jacobian, low_rank_switches, low_rank_balance, low_rank_support = (None,) * 4 if low is None else low
    linear_block, jacobian = structure.linear_block, structure.jacobian
    batch, n = u0.shape
    dtype = u0.dtype
    lane = jax.tree_util.tree_map(lambda a: a[0], args)
    t_ex, u_ex = jnp.zeros((), dtype), u0[0]
    rhs_c, rhs_k = jax.closure_convert(rhs, t_ex, u_ex, lane)

    def convert(fn):
        return (None, []) if fn is None else jax.closure_convert(fn, u_ex, lane)

    ev_c, ev_k = convert(event)
    lr_c, lr_k = convert(low_rank_jacobian)
    sw_c, sw_k = convert(low_rank_switches)
    jac_c, jac_k = (None, []) if jacobian is None else jax.closure_convert(jacobian, t_ex, u_ex, lane)
    bl_c, bl_k = None, []
    if low_rank_balance is not None and low_rank_switches is not None and isinstance(integrator.newton.valves, BalancedValves):
        drops = jnp.zeros(jax.eval_shape(low_rank_switches, u_ex, lane)[1].shape, dtype)
        bl_c, bl_k = jax.closure_convert(low_rank_balance, drops, drops, lane)
    cols = None if linear_block is None else jnp.asarray(linear_block.columns, dtype)
    cap = int(np.ceil(integrator.differentiation.record_per_sample * n_samples)) + integrator.differentiation.record_extra
    static = _ReverseStatic(
        rhs_c,
        ev_c,
        lr_c,
        sw_c,
        None if linear_block is None else linear_block._replace(columns=None),
        float(sample_dt),
        int(n_samples),
        integrator,
        float(rtol),
        float(atol),
        float(pcoeff),
        float(icoeff),
        max_steps,
        cap,
        low_rank_support,  # checked by integrate_batch
        jac_c,
        bl_c,
    )
    h0 = jnp.full((batch,), integrator.controller.first_step, dtype) if h0 is None else jnp.asarray(h0, dtype)
    ys, status, num_steps, num_rejected, h = _reverse_solve(static, u0, jnp.asarray(t0, dtype), h0, rhs_k, args, (ev_k, lr_k, sw_k, jac_k, bl_k), cols)
    return BatchedSolution(ys=ys, status=status, num_steps=num_steps, num_rejected=num_rejected, h=h)
