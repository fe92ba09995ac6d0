"""The valve-aware simplified-Newton iteration of an implicit stage, all lanes in lockstep.

A check valve's flow law has a kink where its pressure drop crosses zero and a slope that jumps
there, so a valve that opens inside a step makes the start's iteration matrix useless. The
iteration here corrects the matrix at every iterate for the switching laws' slopes
(Sherman-Morrison on their rank-m term), and, as the solver's :class:`~wecjax.fused.Valves`
strategy says, either cuts an iteration at a kink (:class:`~wecjax.fused.CutValves`) or lands
each law on its balance (:class:`~wecjax.fused.BalancedValves`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .linalg import low_rank_dot, _matvec_lanes_first
from .solver import CutValves

# A Newton step that would take a check valve across its kink (its pressure drop through zero) is
# cut short, once per valve and stage, to land this fraction of the drop short of the kink, on the
# open side (see newton_iterate).
_KINK_MARGIN = 1e-3
# Iterations that always run, as straight-line code; the rest run in a loop only while a lane of
# the group has not converged (in groups of 8 lanes, all lanes have often converged after two).
_UNROLLED = 2


def newton_iterate(f, kappa, balance, integrator, support, z, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, live):
    """Simplified Newton on the stage equation z - base - hg f(t_i, z, args, *f_consts) = 0 from
    the predictor z, lane by lane (arrays batch-last), with the iteration matrix ``m_inv`` =
    (I - hg J)^-1 (lanes first, (B, n, n): :func:`_lanes_first`), at most
    ``integrator.newton.iterations`` iterations and the convergence test ``integrator.newton.tolerance``;
    a lane whose iteration has not converged rejects its step.
    Straight-line code that XLA fuses, lanes iterating in lockstep. The first two iterations
    always run; the rest run, all lanes together, in a loop that stops once every lane in
    ``live`` has converged or failed (a converged lane's iterate stops moving, so stopping
    changes no lane's result).

    ``correction``: None, or (kappa0, M a, b, b^T M a) of the valve-aware iteration, with
    ``kappa(z, args, *k_consts)`` -> (slopes, switches) at an iterate, and ``support`` the rows
    of a and b that can be nonzero (or None: :func:`low_rank_dot`). Each iteration then uses
    the iteration matrix corrected for the slopes at its iterate (:func:`_newton_update`), and a
    step that takes a switch s_k (a valve's pressure drop, b_k^T z to first order) across zero
    is cut to land a fraction ``_KINK_MARGIN`` of s_k short of zero on the open side (s > 0),
    once per valve and stage (:class:`~wecjax.fused.CutValves`; with ``balance``, the model's
    ``low_rank_balance`` called as ``balance(c, g, args, *b_consts)``, and
    :class:`~wecjax.fused.BalancedValves`, each iteration instead takes the laws at their balance,
    :func:`_balanced_update`, and nothing is cut). Without the cut the iteration cycles: from
    a shut valve the iterate jumps far into the open side, where the turbulent law's tangent,
    concave, throws it back shut, and so on (nearly all the rejected steps of a loose solve, when measured). From the kink the open (laminar) slope takes
    it to the stage in one more iteration, or a little past it into the shut side when the valve
    stays shut, where the next iteration is linear. The contraction rate is not measured across
    a cut step (it would read as divergence or convergence where there is neither).
    Returns (z, converged and finite)."""
    kinks = correction is not None

    def iterate(c):
        z, dnorm_prev, conv, ok, fresh, cut = c
        slopes = switch = None
        if kinks:
            slopes, switch = kappa(z, args, *k_consts)
        r = z - base - hg * f(t_i, z, args, *f_consts)
        if balance is not None and switch is not None:
            dz = -_balanced_update(balance, r, switch, hg, m_inv, correction, args, b_consts, support)
        else:
            dz = -_newton_update(f, kappa, z, r, hg, m_inv, correction, args, k_consts, slopes, support)
        was_cut = jnp.zeros(hg.shape, bool)
        if switch is not None and isinstance(integrator.newton.valves, CutValves) and balance is None:
            switch_new = switch + low_rank_dot(correction[2], dz, support)
            cross = ((switch > 0) != (switch_new > 0)) & ~cut
            frac = switch / jnp.where(cross, switch - switch_new, 1.0) * (1.0 - _KINK_MARGIN * jnp.sign(switch))
            a = jnp.min(jnp.where(cross, frac, 1.0), axis=0)
            cut = cut | (cross & (frac <= a[None]))
            was_cut = a < 1.0
            dz = dz * jnp.clip(a, 0.0, 1.0)[None]
        dnorm = jnp.max(jnp.abs(dz / sc), axis=0)
        rate = dnorm / jnp.maximum(dnorm_prev, 1e-300)
        z = jnp.where(conv, z, z + dz)
        ok = ok & (conv | fresh | (rate <= 2.0))
        eta = jnp.minimum(rate, 0.99) / (1 - jnp.minimum(rate, 0.99))
        # A cut step says nothing about convergence, not even a zero one (a drop exactly at zero, as
        # at rest in the initial state, gives a cut to the kink itself).
        conv = conv | (~was_cut & ((~fresh & (eta * dnorm < integrator.newton.tolerance)) | (dnorm <= 1e-10)))
        ok = ok & jnp.isfinite(dnorm)
        return z, dnorm, conv, ok, was_cut, cut

    shape = hg.shape
    c = (
        z,
        jnp.full(shape, jnp.inf, z.dtype),
        jnp.zeros(shape, bool),
        jnp.ones(shape, bool),
        jnp.ones(shape, bool),
        jnp.zeros(correction[0].shape, bool) if kinks else None,
    )
    for _ in range(min(_UNROLLED, integrator.newton.iterations)):
        c = iterate(c)
    if integrator.newton.iterations > _UNROLLED:

        def unfinished(wc):
            i, c = wc
            return (i < integrator.newton.iterations - _UNROLLED) & ~jnp.all(c[2] | ~c[3] | ~live)

        _, c = jax.lax.while_loop(unfinished, lambda wc: (wc[0] + 1, iterate(wc[1])), (jnp.zeros((), jnp.int32), c))
    z, _, conv, ok = c[:4]
    return z, conv & ok


def _balanced_update(balance, r, switch, hg, m_inv, correction, args, b_consts, support):
    """The Newton update of the valve-aware iteration with each switching law at its balance
    rather than on its tangent: the stage equation linearised in everything but the laws' flows
    q_k(s_k), which enter it exactly, as hg a_k q_k. Term by term (as :func:`_newton_update`),
    with M_0 = (M^-1 + hg kappa0_k a_k b_k^T)^-1 the iteration matrix without law k's slope,
    b_k^T M_0 = b_k^T M / D_k and M_0 a_k = M a_k / D_k, D_k = 1 + hg kappa0_k b_k^T M a_k: the
    step dz = -M_0 r + hg M_0 a_k (q_k' - q_k) takes s_k to s_k' = c_k + g_k q_k', with
    c_k = s_k - b_k^T M r / D_k - g_k q_k and the compliance g_k = hg b_k^T M a_k / D_k, and
    ``balance(c, g, args, *b_consts)`` gives the flow q_k' of that balance (the model's
    ``low_rank_balance``). So dz = -M r + M a_k hg (kappa0_k b_k^T M r + q_k' - q_k) / D_k,
    which is :func:`_newton_update`'s step when q_k is linear in s_k, with slope kappa_k.
    For a check valve, whose turbulent law is concave, the tangent from a shut valve throws the
    iterate far into the open side and back; the balance lands it where the valve's flow
    matches the pressure change that flow makes. Returns the update (dz = -update)."""
    kappa0, m_a, lr_bv, b_m_a = correction
    m_r = _matvec_lanes_first(m_inv, r)
    rho = low_rank_dot(lr_bv, m_r, support)
    d = 1.0 + hg * kappa0 * b_m_a
    g = jnp.minimum(hg * b_m_a / d, 0.0)  # <= 0 for a law that lowers its own drop
    q = balance(switch, jnp.zeros_like(switch), args, *b_consts)
    q_new = balance(switch - rho / d - g * q, g, args, *b_consts)
    return m_r - jnp.einsum("ikb,kb->ib", m_a, hg * (kappa0 * rho + q_new - q) / d)


def _newton_update(f, kappa, z, r, hg, m_inv, correction, args, k_consts, slopes=None, support=None):
    """The iteration matrix applied to a residual r at the iterate z: M r, or with the valve-aware
    correction (M^-1 - hg dk_k a_k b_k^T)^-1 r = M r + M a_k hg dk_k b_k^T M r / (1 - hg dk_k b_k^T M a_k)
    for the slopes' change dk = kappa(z) - kappa0 (Sherman-Morrison, term by term); ``slopes``:
    kappa(z) if already at hand; ``support``: as in :func:`newton_iterate`."""
    dz = _matvec_lanes_first(m_inv, r)
    if correction is not None:
        kappa0, m_a, lr_bv, b_m_a = correction
        if slopes is None:
            slopes = kappa(z, args, *k_consts)[0]
        dk = (slopes - kappa0) * hg
        dz = dz + jnp.einsum("ikb,kb->ib", m_a, dk * low_rank_dot(lr_bv, dz, support) / (1.0 - b_m_a * dk))
    return dz
