"""Level crossings of sampled signals: hard counts (for reporting) and soft, differentiable ones.

Sampling: a crossing is missed only if the signal crosses a level and comes back between two
samples. With the reference machine the fastest motion is the HFO at omega_n(X); inside the
end stops (|X| <= X_end = 2 m) omega_n <= 12.3 rad/s (period >= 0.51 s), so the default
sample interval of 0.01 s puts more than 50 samples in every HFO period, and a missed pair
needs an excursion beyond the level smaller than ~ omega^2 A dt^2 / 8 ~ 1e-6 m for a 1 cm
oscillation: below any bore resolution. ``experiments`` and tests check counts against
exact ones for analytic signals.

Soft count of level c: sum_k |sigma((x_{k+1} - c)/w) - sigma((x_k - c)/w)|, sigma the
logistic function and w the smoothing width [m]. Each crossing contributes ~1 and each
non-crossing interval ~0 once |x - c| >> w at the samples, so the soft count tends to the hard
count as w -> 0 (tested), while being differentiable in the samples for any w > 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["LevelCounts", "level_counts", "hard_crossings", "soft_crossings", "reversals"]


class LevelCounts(NamedTuple):
    """For each sample x_k, how many levels lie at or below it (``at_or_below``) and strictly
    below it (``below``); the two differ only for a sample exactly on a level."""

    at_or_below: jax.Array
    below: jax.Array


def level_counts(x, levels) -> LevelCounts:
    """:class:`LevelCounts` of the samples ``x`` against ``levels``, which must be strictly
    increasing: one binary search per sample. Compute it once when several statistics of the
    same samples need it (:func:`hard_crossings`' ``counts``)."""
    x, levels = jnp.asarray(x), jnp.asarray(levels)
    at_or_below = jnp.searchsorted(levels, x, side="right")
    on_level = (at_or_below > 0) & (levels[jnp.maximum(at_or_below - 1, 0)] == x)
    return LevelCounts(at_or_below, at_or_below - on_level.astype(at_or_below.dtype))


def hard_crossings(x, levels, weights=None, *, counts: LevelCounts | None = None):
    """Number (or weighted sum) of crossings of each level by the sampled signal ``x``.

    An interval (x_k, x_{k+1}) crosses level c when min < c < max. ``levels`` must be strictly
    increasing. ``weights``: None (counts), one weight per interval (n - 1,), e.g. the pressure
    there, for the sum of weights over crossings, or several weightings at once (k, n - 1),
    which share one search of the levels; the result is then (k, n_levels). ``counts``: the
    samples' :func:`level_counts`, if already at hand. O(n log n_levels) time, O(n + n_levels)
    memory (a difference array).
    """
    x = jnp.asarray(x)
    levels = jnp.asarray(levels)
    w = jnp.ones(x.shape[0] - 1, dtype=x.dtype) if weights is None else jnp.asarray(weights)
    if w.ndim not in (1, 2) or w.shape[-1] != x.shape[0] - 1:
        raise ValueError(f"weights must be (n - 1,) or (k, n - 1) for {x.shape[0]} samples, got shape {w.shape}")
    c = level_counts(x, levels) if counts is None else counts
    # The levels an interval crosses are those above its lower end and below its upper end:
    # indices first..stop-1, with first the levels at or below the lower sample and stop the
    # levels strictly below the upper one (both monotone in the sample).
    # (An interval that stays on a level has stop < first: it crosses nothing, and adds nothing.)
    first = jnp.minimum(c.at_or_below[:-1], c.at_or_below[1:])
    stop = jnp.maximum(jnp.maximum(c.below[:-1], c.below[1:]), first)
    n = levels.shape[0]
    rows = w.T if w.ndim == 2 else w
    diff = jnp.zeros((n + 1, *rows.shape[1:]), dtype=w.dtype).at[first].add(rows).at[stop].add(-rows)
    out = jnp.cumsum(diff, axis=0)[:n]
    return out.T if w.ndim == 2 else out


def soft_crossings(x, levels, width, weights=None, batch_size: int = 9):
    """Smooth crossing counts (see module docstring) of each level; differentiable in ``x``.

    ``weights``: None (counts), one weight per interval (n - 1,), or several weightings at once
    (k, n - 1), e.g. the counts' ones and the pressure, which then share each level's sigmoids
    (the dominant cost: one exp and one division per sample and level); the result is then
    (k, n_levels), row j what ``weights[j]`` alone gives.

    ``batch_size``: levels evaluated at once (``lax.map``'s); only the speed depends on it (the
    default 9 was the fastest measured, against 1 and 27).

    Under reverse mode each level's sigmoids are recomputed in the backward pass
    (``jax.checkpoint``) instead of stored: stored, they are levels x samples values per chunk
    (78 MB per array for the design objective's 4 lanes x 81 levels x 6 chunks of a 300 s solve),
    freshly paged in at every call; recomputed, the gradient is faster, needs less memory and is
    the same to every digit. Forward mode is unaffected."""
    x = jnp.asarray(x)
    w = jnp.ones(x.shape[0] - 1) if weights is None else jnp.asarray(weights)
    if w.ndim not in (1, 2) or w.shape[-1] != x.shape[0] - 1:
        raise ValueError(f"weights must be (n - 1,) or (k, n - 1) for {x.shape[0]} samples, got shape {w.shape}")

    @jax.checkpoint
    def one(level):
        s = jax.nn.sigmoid((x - level) / width)
        return jnp.sum(jnp.abs(jnp.diff(s)) * w, axis=-1)

    out = jax.lax.map(one, jnp.asarray(levels), batch_size=batch_size)  # (n_levels,) or (n_levels, k)
    return out if w.ndim == 1 else out.T


def reversals(v, threshold, last_sign=0.0):
    """Sign changes of ``v`` ignoring samples with |v| <= ``threshold`` (hysteresis).

    Returns (count, sign of the last sample beyond the threshold) so that counting can
    continue across chunks. ``last_sign`` 0 means none seen yet.
    """

    def step(sign, vk):
        new = jnp.where(vk > threshold, 1.0, jnp.where(vk < -threshold, -1.0, 0.0))
        flip = (new != 0) & (sign != 0) & (new != sign)
        return jnp.where(new != 0, new, sign), flip

    sign, flips = jax.lax.scan(step, jnp.asarray(last_sign, dtype=jnp.float64), jnp.asarray(v))
    return jnp.sum(flips), sign
