"""Linear algebra across lanes: small matrices with the batch axis last, inverted and applied
as element-wise loops over contiguous lanes (which XLA vectorises) instead of one LAPACK call per
lane; the low-rank and block structure the compressible model's Jacobian has; and the pass that
forms a step's Jacobian."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..solvers import value_and_jacobians

__all__ = ["inverse", "matvec", "block_inverse", "jacobian_pass", "check_support", "low_rank_dot", "inverse_times_low_rank"]


def inverse(w):
    """Inverses of a batch of small matrices, batch axis last: ``w`` has shape (n, n, B).

    Gauss-Jordan elimination without pivoting, as n rank-one updates of the whole (n, n, B)
    array, so XLA runs a few fused element-wise loops over contiguous lanes instead of one
    LAPACK call per lane, and each solve is then a mat-vec instead of a triangular solve
    (``wecjax/fused/README.md`` has the comparison).
    No pivoting is safe for the Newton matrix I - h gamma J (and the Rosenbrock matrix
    I / (h gamma) - J) when h is small enough: the matrix is then diagonally dominant. A zero
    or tiny pivot gives non-finite stages, which the integrator rejects, shrinking h.
    """
    n = w.shape[0]
    for k in range(n):
        p = 1.0 / w[k, k]
        row = (w[k] * p).at[k].set(p)
        col = w[:, k]
        w = w - col[:, None] * row[None]
        w = w.at[:, k].set(-col * p)
        w = w.at[k].set(row)
    return w


def matvec(m, x):
    """``m @ x`` lane by lane for m (n, n, B) and x (n, B)."""
    return jnp.einsum("ijb,jb->ib", m, x)


def _lanes_first(m):
    """A matrix (n, n, B) that several mat-vecs use, laid out lanes first: (B, n, n).

    XLA's CPU dot wants its batch dimension major, so for a lanes-last matrix (the layout in
    which :func:`inverse`'s element-wise updates vectorise over lanes) it inserts copies into a
    lanes-first layout for the mat-vecs. Moved here once per step, the matrix is in the layout
    every mat-vec of the step takes. Only the ESDIRK path uses it; the Rosenbrock stages (not a
    default) keep their lanes-last matrix."""
    return jnp.moveaxis(m, -1, 0)


def _matvec_lanes_first(m, x):
    """``m @ x`` lane by lane for m (B, n, n) (:func:`_lanes_first`) and x (n, B)."""
    return jnp.einsum("bij,jb->ib", m, x)


def check_support(support, n: int):
    """A low-rank term's support, checked: for each column k, the states (rows) in which a_k and
    b_k may be nonzero, as a tuple of tuples of ints (static), or None (dense)."""
    if support is None:
        return None
    out = tuple(tuple(int(j) for j in rows) for rows in support)
    if not out or any(not rows or min(rows) < 0 or max(rows) >= n or len(set(rows)) != len(rows) for rows in out):
        raise ValueError(f"low_rank_support must give each column distinct rows in [0, {n}), got {support!r}")
    return out


def low_rank_dot(b, v, support):
    """b_k^T v_k for each column k of the low-rank factor b (n, m, B), with v (n, B) the same
    vector for every column or (n, m, B) one per column: (m, B). With ``support``
    (:func:`check_support`) only the rows each column can be nonzero in are summed: for the
    compressible model's valves two of 13, as a few products instead of a contraction."""
    if support is None:
        return jnp.einsum("jkb,jb->kb", b, v) if v.ndim == 2 else jnp.einsum("jkb,jkb->kb", b, v)
    if len(support) != b.shape[1]:
        raise ValueError(f"low_rank_support has {len(support)} columns, the low-rank factors {b.shape[1]}")
    at = (lambda j, k: v[j]) if v.ndim == 2 else (lambda j, k: v[j, k])  # noqa: E731
    return jnp.stack([sum(b[j, k] * at(j, k) for j in rows) for k, rows in enumerate(support)])


def inverse_times_low_rank(m_inv, a, support):
    """M a_k for M (B, n, n) (:func:`_lanes_first`) and the columns a_k of a (n, m, B): (n, m, B);
    with ``support``, as a sum of M's columns at each a_k's nonzero rows."""
    if support is None:
        return jnp.einsum("bij,jkb->ikb", m_inv, a)
    if len(support) != a.shape[1]:
        raise ValueError(f"low_rank_support has {len(support)} columns, the low-rank factors {a.shape[1]}")
    return jnp.stack([sum(m_inv[:, :, j].T * a[j, k][None] for j in rows) for k, rows in enumerate(support)], axis=1)


def _check_block(block, n: int):
    """The block's static structure, checked: (indices, the other states)."""
    idx = tuple(int(j) for j in block.indices)
    rest = [j for j in range(n) if j not in idx]
    if not idx or len(set(idx)) != len(idx) or not all(0 <= j < n for j in idx):
        raise ValueError(f"linear_block's indices must be distinct states in [0, {n}), got {idx}")
    if block.input not in rest or block.output not in rest:
        raise ValueError(f"linear_block's input and output must be states outside the block, got {block.input}, {block.output}")
    if jnp.shape(block.columns) != (n, len(idx)):
        raise ValueError(f"linear_block's columns must have shape ({n}, {len(idx)}), got {jnp.shape(block.columns)}")
    return idx, rest


def jacobian_pass(rhs, n: int, linear_block=None, time_derivative: bool = True, jacobian=None):
    """The per-lane ``(t, u, args) -> (f, (df/dt, df/du))`` of a step's start: one forward-mode
    pass, with tangents along t and every state, or with a ``linear_block``
    (:class:`wecjax.model.LinearBlock`) along t and the states outside it only (the block's
    columns are given). Under ``jax.jvp`` the value carries tangents; df/dt and the Jacobian
    only build the iteration matrices and are held fixed (no second derivatives are formed).
    ``time_derivative=False``: no tangent along t, and zeros for df/dt (only the Rosenbrock
    stages use it; for the ESDIRKs it would be one tangent in 8 of the compressible model's
    pass, and the only one through the excitation table).
    ``jacobian``: a per-lane ``jacobian(t, u, args) -> df/du`` (n, n) formed by hand (e.g.
    :meth:`wecjax.model.Compressible.jacobian`, which costs less than the tangents through the
    whole rhs): the pass then evaluates the rhs, that, and df/dt by one tangent along t if asked."""
    if jacobian is not None:

        def given(t, u, a):
            if time_derivative:
                f, dfdt = jax.jvp(lambda tt: rhs(tt, u, a), (t,), (jnp.ones_like(t),))
            else:
                f = rhs(t, u, a)
                dfdt = jnp.zeros_like(f)
            return f, jax.lax.stop_gradient((dfdt, jacobian(t, jax.lax.stop_gradient(u), a)))

        return given
    forward_pass = functools.partial(value_and_jacobians, time_derivative=time_derivative)
    if linear_block is None:

        def full(t, u, a):
            f, derivs = forward_pass(lambda tt, y: rhs(tt, y, a), t, u)
            return f, jax.lax.stop_gradient(derivs)

        return full
    idx, rest = _check_block(linear_block, n)
    block_cols = jax.lax.stop_gradient(linear_block.columns)
    sel = np.asarray(rest)

    def reduced(t, u, a):
        def with_rest(uv):
            # u with its `rest` entries replaced by uv, built by slicing and concatenation (no
            # scatter: a loop body free of scatters can be compiled as one kernel on CPU).
            return jnp.concatenate([uv[rest.index(j), None] if j in rest else u[j, None] for j in range(n)])

        f, (dfdt, jac_rest) = forward_pass(lambda tt, uv: rhs(tt, with_rest(uv), a), t, u[sel])
        cols = {j: jac_rest[:, i] for i, j in enumerate(rest)} | {j: block_cols[:, i] for i, j in enumerate(idx)}
        return f, jax.lax.stop_gradient((dfdt, jnp.stack([cols[j] for j in range(n)], axis=1)))

    return reduced


def block_inverse(w, linear_block):
    """``inverse(w)`` for w = alpha I + beta J, batch axis last (n, n, B), where J has the
    structure of a :class:`wecjax.model.LinearBlock` (r: its states, c: the others): the rows
    r of w meet c only in the input's column and the columns r meet c only in the output's row.
    So w_rc = w_r,in e_in^T and w_cr = e_out w_out,r^T are rank one, and by the Schur complement

        S = w_cc - w_cr w_rr^-1 w_rc   (w_cc with w_out,r . p taken off its (out, in) entry),
        p = w_rr^-1 w_r,in,   q^T = w_out,r^T w_rr^-1,
        w^-1 = [[S^-1, -S^-1 e_out q^T], [-p e_in^T S^-1, w_rr^-1 + (S^-1)_in,out p q^T]]

    it takes two Gauss-Jordan inverses of sizes k and n - k and outer products, instead of one
    of size n, about half the work for the 13-state model (k = 6). Without pivoting, as
    :func:`inverse`."""
    n = w.shape[0]
    idx, rest = _check_block(linear_block, n)
    r, c = np.asarray(idx), np.asarray(rest)
    c_in, c_out = rest.index(linear_block.input), rest.index(linear_block.output)
    inv_rr = inverse(w[np.ix_(r, r)])
    p = jnp.einsum("ijb,jb->ib", inv_rr, w[r, linear_block.input])
    q = jnp.einsum("jb,jkb->kb", w[linear_block.output, r], inv_rr)
    inv_cc = inverse(w[np.ix_(c, c)].at[c_out, c_in].add(-jnp.sum(w[linear_block.output, r] * p, axis=0)))
    inv_cr = -inv_cc[:, c_out][:, None] * q[None]
    inv_rc = -p[:, None] * inv_cc[c_in][None]
    inv_rr = inv_rr + p[:, None] * (inv_cc[c_in, c_out] * q)[None]
    full = jnp.concatenate([jnp.concatenate([inv_cc, inv_cr], axis=1), jnp.concatenate([inv_rc, inv_rr], axis=1)], axis=0)
    back = np.argsort(np.concatenate([c, r]))
    return full[back][:, back]
