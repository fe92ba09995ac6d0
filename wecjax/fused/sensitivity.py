"""The tangent of an implicit stage: not that of its Newton iterations but the staggered one
(CVODES's staggered corrector), a few iterations of the stage equation linearised at the
converged stage; its transpose gives reverse mode's cotangent."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .newton import newton_iterate, _newton_update


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2, 3, 4, 5))
def staggered_newton(
    f, kappa, balance, integrator, support, jac, z, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, j_consts, live, known=None
):
    """:func:`newton_iterate`, whose tangent is not that of its iterations but the staggered one (as
    CVODES's staggered corrector): after the stage has converged to z*,
    ``integrator.newton.sensitivity_iterations`` iterations of the linearised stage equation at z*,
    dz - dbase - d(hg) f - hg (J(z*) dz + f_args dargs + ...) = 0, with the same iteration
    matrix, from the predictor's tangent. The primal solve carries no tangents.
    ``jac``: the hand-formed Jacobian, ``jac(t, z, args, *j_consts) -> (n, n, B)``, or None (the
    rhs's linearisation at z*). With it, J(z*) dz is that matrix's product, whose transpose in
    reverse mode is a mat-vec instead of a VJP of the rhs (the same to rounding).
    ``known``: the converged stage z* itself, if already known (the reverse pass's replay of an
    accepted step takes its stages from the record): no Newton iterations then, only the
    tangent (its own tangent is not used)."""
    if known is not None:
        return known, jnp.ones(hg.shape, bool)
    return newton_iterate(f, kappa, balance, integrator, support, z, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, live)


def _is_zero(t):
    return isinstance(t, jax.custom_derivatives.SymbolicZero)


def _jvp_nonzero(fun, primals, tangents):
    """``jax.jvp(fun, primals, tangents)`` along the leaves whose tangents are not symbolic zeros
    only (the others held at their primal values); (fun(*primals), None) if there are none."""
    leaves, tree = jax.tree_util.tree_flatten(primals)
    dleaves = jax.tree_util.tree_leaves(tangents, is_leaf=_is_zero)
    live = [i for i, d in enumerate(dleaves) if not _is_zero(d)]
    if not live:
        return fun(*primals), None

    def along(*xs):
        full = list(leaves)
        for i, x in zip(live, xs):
            full[i] = x
        return fun(*jax.tree_util.tree_unflatten(tree, full))

    return jax.jvp(along, [leaves[i] for i in live], [dleaves[i] for i in live])


def _staggered_newton_jvp(f, kappa, balance, integrator, support, jac, primals, tangents):
    # Symbolic zeros: most of the arguments (the excitation table, often the time) have no
    # tangent, and instantiating zeros the size of the table at every stage would cost more
    # than the tangent itself.
    if integrator.matrix_reuse is not None:
        raise ValueError(
            "FusedSolver(matrix_reuse=...) is for solves that are not differentiated: a stage's "
            "tangent takes sensitivity_iterations iterations with the reused matrix"
        )
    z0, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, j_consts, live, known = primals
    dz0, dbase, dt_i, dhg, _, _, _, dargs, df_consts, _, _, _, _, _ = tangents
    z, good = staggered_newton.fun(
        f, kappa, balance, integrator, support, jac, z0, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, j_consts, live, known
    )
    fz, f_others = _jvp_nonzero(lambda tt, aa, cc: f(tt, z, aa, *cc), (t_i, args, f_consts), (dt_i, dargs, df_consts))
    forcing = jnp.zeros_like(z) if _is_zero(dbase) else dbase
    if not _is_zero(dhg):
        forcing = forcing + dhg * fz
    if f_others is not None:
        forcing = forcing + hg * f_others
    if jac is None:
        _, jac_z = jax.linearize(lambda zz: f(t_i, zz, args, *f_consts), z)
    else:  # the hand-formed Jacobian at z (n, n, B): its transpose is a mat-vec, not a VJP of the rhs
        jz = jax.lax.stop_gradient(jac(t_i, z, args, *j_consts))
        jac_z = lambda w: jnp.einsum("ijb,jb->ib", jz, w)  # noqa: E731
    w = jnp.zeros_like(z) if _is_zero(dz0) else dz0
    for _ in range(integrator.newton.sensitivity_iterations):
        r = w - forcing - hg * jac_z(w)
        w = w - _newton_update(f, kappa, z, r, hg, m_inv, correction, args, k_consts, support=support)
    return (z, good), (w, np.zeros(good.shape, jax.dtypes.float0))


staggered_newton.defjvp(_staggered_newton_jvp, symbolic_zeros=True)
