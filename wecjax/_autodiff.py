"""Differentiation helpers for the model's equations."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _scaled(fn, s, args):
    out = jax.eval_shape(fn, *args)
    return jax.lax.cond(s == 0, lambda a: jnp.zeros(out.shape, out.dtype), lambda a: s * fn(*a), args)


@_scaled.defjvp
def _scaled_jvp(fn, primals, tangents):
    s, args = primals
    ds, dargs = tangents
    value, dvalue = jax.jvp(fn, args, dargs)
    return _scaled(fn, s, args), s * dvalue + value * ds


def scaled_by(s, fn, *args):
    """``s * fn(*args)`` for a scalar ``s``, with ``fn`` not evaluated while ``s`` is 0 (under
    ``vmap`` over ``s`` it is), and the derivatives of every order those of ``s * fn(*args)``.

    Use it for a term that a parameter switches off at 0 and whose ``fn`` is costly, such as
    the effective bulk modulus's air term at ``oil.air_fraction = 0``. The value costs one
    ``lax.cond``; a derivative evaluates ``fn`` and its tangent whatever ``s`` is."""
    return _scaled(fn, s, args)
