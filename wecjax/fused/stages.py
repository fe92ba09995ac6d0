"""One step's stages for every lane: Kvaerno's ESDIRK stages by the valve-aware Newton
iteration, or Rosenbrock stages by linear solves, with the iteration matrix (fresh, or kept under
:class:`~wecjax.fused.MatrixReuse`) and the error estimate the controller reads."""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .linalg import inverse_times_low_rank, _lanes_first, low_rank_dot, _matvec_lanes_first, block_inverse, inverse, jacobian_pass, matvec
from .sensitivity import staggered_newton
from .solver import BalancedValves, FusedSolver
from .structure import LowRank, Structure
from .tableaus import ESDIRK, ROSENBROCK, diagonal


def _checks_samples(integrator: FusedSolver) -> bool:
    """Whether a step across a switch must match its interior stage too (``Valves.check_samples``)."""
    return integrator.newton.valves is not None and integrator.newton.valves.check_samples


class _Lanes(eqx.Module):
    """The integrator's per-lane state; vectors are (n, B), the Jacobian (n, n, B)."""

    t: jax.Array
    u: jax.Array
    f: jax.Array
    dfdt: jax.Array
    jac: jax.Array
    h: jax.Array
    inv_err_prev: jax.Array
    rejected_last: jax.Array
    next_sample: jax.Array
    status: jax.Array
    num_steps: jax.Array
    num_rejected: jax.Array
    # With FusedSolver.matrix_reuse: the iteration matrix kept from an earlier attempt and
    # what it was formed with (_step_functions' esdirk_stages); None otherwise.
    matrix: tuple | None = None


def _tolerances(integrator: FusedSolver, rtol, atol, n: int):
    """(rtol, atol) per state, shape (n, 1) against the lanes-last states, with
    ``integrator.controller.state_tolerance_factors``; the scalars themselves when there are none."""
    if not integrator.controller.state_tolerance_factors:
        return rtol, atol
    w = np.ones((n, 1))
    for i, factor in integrator.controller.state_tolerance_factors:
        if i >= n:
            raise ValueError(f"state_tolerance_factors names state {i}, but there are {n} states")
        w[i] = factor
    return rtol * w, atol * w


def _step_functions(rhs, args, n: int, integrator: FusedSolver, rtol, atol, structure: Structure, dtype):
    """The per-lane functions of a step, vmapped so that vectors come out batch-last ((n, B),
    (n, n, B)): (f_b, fj_b, kappa_b, stages, initial_matrix) with f_b(t, u, args) the rhs,
    fj_b(t, u, args) -> (f, (df/dt, df/du)) the step's start pass, kappa_b(u, args) ->
    (slopes, switches) or None, stages(lanes, h, running, known=None) -> (u1, error estimate,
    solved, interior stage or None, kept matrix or None, inner stages or None) one step's stages
    on ``args`` (``known``: the converged implicit stages, if known, the last of them the step's
    end: then no Newton iterations; "inner stages": the converged implicit stages before the
    last, (S, n, B), for the reverse pass's record), and initial_matrix(lanes) the
    ``_Lanes.matrix`` a solve starts with (:class:`~wecjax.fused.MatrixReuse`). The loop steps
    with them, and the reverse pass replays accepted steps with them."""
    low = structure.low_rank or LowRank(None)
    fns = _lane_functions(
        rhs, args, n, integrator, rtol, atol, low.jacobian, low.switches, structure.linear_block, dtype, low.support, structure.jacobian, low.balance
    )
    stages = _rosenbrock_stages if integrator.method in ROSENBROCK else _esdirk_stages
    return fns.f_b, fns.fj_b, fns.kappa_b, functools.partial(stages, fns), functools.partial(_initial_matrix, fns)


class _Fns(NamedTuple):
    """A solve's per-lane functions and constants, batch-last (:func:`_lane_functions`)."""

    integrator: FusedSolver
    args: object
    rtol: object
    atol: object
    eye: object
    support: tuple | None
    f_b: Callable
    fj_b: Callable
    jb_b: Callable | None
    lr_b: Callable | None
    kappa_b: Callable | None
    balance_b: Callable | None
    invert: Callable


def _lane_functions(
    rhs, args, n, integrator: FusedSolver, rtol, atol, low_rank_jacobian, low_rank_switches, linear_block, dtype, support, jacobian, low_rank_balance
) -> _Fns:
    """The per-lane functions vmapped so that vectors come out batch-last: (n, B), (n, n, B)."""
    rtol, atol = _tolerances(integrator, rtol, atol, n)  # per state, if the integrator asks
    value_and_frozen_jacobians = jacobian_pass(rhs, n, linear_block, time_derivative=integrator.method in ROSENBROCK, jacobian=jacobian)
    # The hand-formed Jacobian for the stages' tangents, in reverse mode only: there the transpose
    # of its product is a mat-vec where the rhs's linearisation would transpose to a VJP of the
    # rhs; under forward mode's tangents the linearisation costs less than forming J at every
    # stage (the measurements are decision records).
    jb_b = None if jacobian is None or not integrator.reverse else jax.vmap(jacobian, in_axes=(0, 1, 0), out_axes=2)  # (n, n, B)
    lr_b = None if low_rank_jacobian is None else jax.vmap(lambda u, a: jax.lax.stop_gradient(low_rank_jacobian(u, a)), in_axes=(1, 0), out_axes=(1, 2, 2))
    if low_rank_switches is None and low_rank_jacobian is not None:
        low_rank_switches = lambda u, a: (low_rank_jacobian(u, a)[0], None)  # noqa: E731
    kappa_b = None if low_rank_switches is None else jax.vmap(lambda u, a: jax.lax.stop_gradient(low_rank_switches(u, a)), in_axes=(1, 0), out_axes=1)
    balance_b = (
        None
        if low_rank_balance is None or not isinstance(integrator.newton.valves, BalancedValves)
        else jax.vmap(lambda c, g, a: jax.lax.stop_gradient(low_rank_balance(c, g, a)), in_axes=(1, 1, 0), out_axes=1)
    )
    return _Fns(
        integrator=integrator,
        args=args,
        rtol=rtol,
        atol=atol,
        eye=jnp.eye(n, dtype=dtype)[:, :, None],
        support=support,
        f_b=jax.vmap(rhs, in_axes=(0, 1, 0), out_axes=1),
        fj_b=jax.vmap(value_and_frozen_jacobians, in_axes=(0, 1, 0), out_axes=(1, (1, 2))),
        jb_b=jb_b,
        lr_b=lr_b,
        kappa_b=kappa_b,
        balance_b=balance_b,
        invert=inverse if linear_block is None else (lambda w: block_inverse(w, linear_block)),
    )


def _rosenbrock_stages(fns: _Fns, s: _Lanes, h, running, known=None):
    """A Rosenbrock step: one inverse and a mat-vec per stage, no iterations."""
    tab = ROSENBROCK[fns.integrator.method]
    w_inv = fns.invert(fns.eye / (h * tab.gamma) - s.jac)
    us = []
    for i in range(tab.stages):
        if i == 0 or (tab.alpha[i] == 0 and not np.any(tab.a[i, :i])):
            r = s.f
        else:
            y_i = s.u + sum(tab.a[i, j] * us[j] for j in range(i) if tab.a[i, j] != 0)
            r = fns.f_b(s.t + tab.alpha[i] * h, y_i, fns.args)
        for j in range(i):
            if tab.c[i, j] != 0:
                r = r + (tab.c[i, j] / h) * us[j]
        if tab.gamma_i[i] != 0:
            r = r + (h * tab.gamma_i[i]) * s.dfdt
        us.append(matvec(w_inv, r))
    u1 = s.u + sum(tab.m[i] * us[i] for i in range(tab.stages) if tab.m[i] != 0)
    e = sum(tab.e[i] * us[i] for i in range(tab.stages) if tab.e[i] != 0)
    if fns.integrator.controller.filter_error:  # (I - h gamma J)^-1 e, with w_inv = h gamma (I - h gamma J)^-1
        e = matvec(w_inv, e) / (h * tab.gamma)
    return u1, e, jnp.ones(h.shape, bool), None, None, None


def _esdirk_matrix(fns: _Fns, s: _Lanes, hg, jac=None):
    """The iteration matrix M = (I - hg J)^-1 at the step's start (lanes first), with J ``jac``
    or else ``s.jac``, and the valve-aware correction's factors formed with it,
    (kappa0, M a, b, b^T M a), or None."""
    m_inv = _lanes_first(fns.invert(fns.eye - hg * (s.jac if jac is None else jac)))
    if fns.lr_b is None:
        return m_inv, None
    # J = (rest) + a diag(kappa) b^T, with kappa jumping as valves open and shut: each iteration
    # corrects M for kappa at its iterate, term by term (Sherman-Morrison; exact when one kappa
    # has changed since the step's start, an approximation when several have).
    kappa0, lr_a, lr_bv = fns.lr_b(s.u, fns.args)
    m_a = inverse_times_low_rank(m_inv, lr_a, fns.support)  # M a_k
    return m_inv, (kappa0, m_a, lr_bv, low_rank_dot(lr_bv, m_a, fns.support))  # ..., b_k^T M a_k


def _kept_matrix(fns: _Fns, s: _Lanes, hg, jac=None):
    """:func:`_esdirk_matrix` as ``_Lanes.matrix`` keeps it (:class:`~wecjax.fused.MatrixReuse`):
    (M, hg, factors or None), the valves' slopes as hg kappa0 of the matrix's formation."""
    m, lo = _esdirk_matrix(fns, s, hg, jac)
    return m, hg, None if lo is None else (hg * lo[0], *lo[1:])


def _step_matrix(fns: _Fns, s: _Lanes, hg, running):
    """The step's iteration matrix and valve correction, and what ``_Lanes.matrix`` keeps (None
    without matrix reuse). With reuse, the matrix of an earlier attempt is kept unless some
    running lane needs a fresh one; then it is formed for all (a conditional on all lanes)."""
    if s.matrix is None:
        return (*_esdirk_matrix(fns, s, hg), None)
    m_prev, hg_prev, low_prev, age, failed = s.matrix
    reuse = fns.integrator.matrix_reuse
    moved = (hg > reuse.factor * hg_prev) | (hg * reuse.factor < hg_prev)
    stale = running & (moved | (age >= reuse.steps) | failed)

    def fresh(_):
        # The Jacobian too is formed only here (the end pass forms only f): fj_b's value is
        # unused, and XLA drops it.
        return *_kept_matrix(fns, s, hg, fns.fj_b(s.t, s.u, fns.args)[1][1]), jnp.zeros_like(age)

    m_inv, hg_m, low, age = jax.lax.cond(jnp.any(stale), fresh, lambda _: (m_prev, hg_prev, low_prev, age), None)
    return m_inv, None if low is None else (low[0] / hg, *low[1:]), (m_inv, hg_m, low, age + 1)


def _esdirk_stages(fns: _Fns, s: _Lanes, h, running, known=None):
    """A Kvaerno ESDIRK step: z_i = y0 + h sum_j a_ij k_j + h gamma k_i, k_i = f(t0 + c_i h, z_i),
    each stage by the simplified Newton iteration with M = (I - h gamma J)^-1. ``known``: the
    converged z_1 ... z_{s-1} if known (a replay of an accepted step: the recorded inner stages
    and the step's end, which is the last stage, the methods being stiffly accurate)."""
    integrator, args = fns.integrator, fns.args
    tab = ESDIRK[integrator.method][0]
    g = float(tab.a_diagonal[1])
    hg = h * g
    m_inv, correction, matrix = _step_matrix(fns, s, hg, running)
    # Under jax.jvp a stage's tangent comes from the linearised stage equation at the converged
    # stage (a custom_jvp, to which the functions' closed-over values, the parameters among them,
    # are passed as explicit arguments).
    f_c, f_consts = jax.closure_convert(fns.f_b, s.t, s.u, args)
    j_c, j_consts = (None, ()) if fns.jb_b is None else jax.closure_convert(fns.jb_b, s.t, s.u, args)
    k_c, k_consts = (None, ()) if fns.kappa_b is None else jax.closure_convert(fns.kappa_b, s.u, args)
    b_c, b_consts = (None, ()) if fns.balance_b is None or correction is None else jax.closure_convert(fns.balance_b, correction[0], correction[0], args)
    ks = [s.f]
    zs = []
    conv_all = jnp.ones(h.shape, bool)
    interior = None  # (c, z) of the first stage strictly inside the step
    for i in range(1, len(tab.b_sol)):
        base = s.u + h * sum(float(tab.a_lower[i - 1][j]) * ks[j] for j in range(i))
        # Predictor z = y0 + h sum_j a_pred_ij k_j. (diffrax's own use of a_pred, extrapolating k_i
        # so that z = base + h gamma k_i, was measured worse: more steps and more rejections.)
        z = s.u + h * sum(float(tab.a_predictor[i - 1][j]) * ks[j] for j in range(i))
        t_i = s.t + float(tab.c[i - 1]) * h
        sc = fns.atol + fns.rtol * jnp.abs(s.u)
        stage_known = None if known is None else known[i - 1]
        z, good = staggered_newton(
            f_c,
            k_c,
            b_c,
            integrator,
            fns.support,
            j_c,
            z,
            base,
            t_i,
            hg,
            sc,
            m_inv,
            correction,
            args,
            f_consts,
            k_consts,
            b_consts,
            j_consts,
            running,
            stage_known,
        )
        zs.append(z)
        # k_i from the stage equation itself (no extra evaluation): k = (z - base) / (h gamma).
        # (Its tangent so too: from the linearisation, dk = J dz + ..., the stiff J multiplies
        # what is left of the tangent's iteration, and the tangents blew up to NaN.)
        ks.append((z - base) / (h * g))
        conv_all = conv_all & good
        if interior is None and 0.0 < float(tab.c[i - 1]) < 1.0:
            interior = (float(tab.c[i - 1]), z)
    e = h * sum(float(tab.b_error[j]) * ks[j] for j in range(len(ks)))
    if integrator.controller.filter_error:  # (I - h gamma J)^-1 e, with the step's iteration matrix
        e = _matvec_lanes_first(m_inv, e)
        if matrix is not None:
            # A kept M formed with a larger h gamma (h_m) divides a stiff component by
            # h_m gamma |lambda| instead of h gamma |lambda|: scaled back by h_m / h, the
            # estimate is at least the fresh one's in stiff and slow components alike.
            e = e * jnp.maximum(1.0, matrix[1] / hg)[None]
    return z, e, conv_all, interior, matrix, jnp.stack(zs[:-1]) if len(zs) > 1 else None


def _initial_matrix(fns: _Fns, s: _Lanes):
    """What ``_Lanes.matrix`` starts as: None without matrix reuse; with it, the matrix for the
    first step's h, marked for a refresh (as if its Newton iteration had failed), so that every
    later one comes from the same code."""
    if fns.integrator.matrix_reuse is None:
        return None
    hg = s.h * diagonal(fns.integrator.method)
    return (*_kept_matrix(fns, s, hg), jnp.zeros(s.h.shape, jnp.int32), jnp.ones(s.h.shape, bool))
