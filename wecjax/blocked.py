"""Blocked periods and the high-frequency oscillation (HFO) in them, folded chunk by chunk.

A *blocked* period is a stretch of time in which no oil flows through the cylinder: all four
check valves shut in the compressible model (P_LP <= P_A, P_B <= P_HP), the buoy stuck in the
incompressible one. In the compressible model the buoy then rides on the oil spring K_fluid(X)
and rings at omega_n(X) (paper Section 3, eq. 27) about its quasi-static equilibrium, the
position where the oil spring balances the slowly varying wave force. Its distance from that
equilibrium is, sample by sample,

    delta = (m + A_inf) dV/dt / (K + S)                 [m],

with K the oil spring at the chambers' pressures (K_fluid(X) of eq. 25 for air-free oil,
:func:`wecjax.pto.chamber_stiffness`), exact for the linearised oscillator and computed from V (central differences of the samples,
accurate to (omega dt)^2 / 6, 0.2 % at omega = 12 rad/s and dt = 0.01 s). At the start of a
period V = 0, so delta there is the buoy's deceleration a over omega_n^2: the HFO's initial
amplitude. The oscillation can stay shut only inside the dead band

    (P_HP - P_LP) A_p (1 + alpha) / K                   [m],

the travel that takes a chamber from one accumulator's pressure to the other's; it is clipped
by a valve opening where it would leave it.

:func:`fold_blocked` adds one chunk's samples of one realization to :class:`BlockedSums`,
carrying a period that is still open across the chunk boundary, so that a period counts once
with its whole duration, amplitude and cycles whatever the chunking. Cost: a few passes over
the chunk's samples, small against the solve. Its values carry no derivatives.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import crossings, pto, spectra
from .params import WEC

__all__ = ["BlockedSums", "AMPLITUDE_BINS", "VALVES", "blocked_samples", "fold_blocked", "zeros", "histogram_median", "predicted_crossing_rate", "periods"]

# Bin edges [m] of the per-period HFO amplitude histogram: 10 per decade from 1 um to 1 m.
AMPLITUDE_BINS = np.logspace(-6.0, 0.0, 61)
VALVES = ("A1", "A2", "B1", "B2")  # A to HP, LP to A, B to HP, LP to B (wecjax.model)


class BlockedSums(eqx.Module):
    """Running sums over the blocked periods of one realization (SI units).

    time: blocked time [s]; periods: completed periods; cycles: HFO cycles summed over them
    ((velocity reversals inside + 1) / 2: the reversal that starts a period, at rest at the
    top of its first swing, is just before it, so N whole oscillations count N); amplitude_hist: completed periods per bin of their largest
    |delta| (:data:`AMPLITUDE_BINS`; below the first edge counts in the first bin);
    amplitude_sum: sum of those amplitudes [m]; entries: periods started; entry_amplitude: sum
    over entries of |delta| at entry, i.e. deceleration / omega_n^2 [m]; entry_deceleration:
    sum of |dV/dt| at entry [m/s^2]; dead_band: sum over entries of the dead band at entry [m];
    exits: for each valve (:data:`VALVES`), the periods it ended by opening; entry_positions:
    entries per bore level (the nearest level to X at entry); crossings,
    pressure_at_crossings: level crossings inside blocked periods and the sealed pressure summed
    over them [Pa] (per level); psd: summed periodograms of V gated to blocked samples, over
    omega^2 [m^2 s/rad]. open, open_amplitude, open_reversals: the period still open at the
    last sample folded (1.0 if any), its largest |delta| so far and its reversals so far.
    """

    time: jax.Array
    periods: jax.Array
    cycles: jax.Array
    amplitude_hist: jax.Array
    amplitude_sum: jax.Array
    entries: jax.Array
    entry_amplitude: jax.Array
    entry_deceleration: jax.Array
    dead_band: jax.Array
    exits: jax.Array
    entry_positions: jax.Array
    crossings: jax.Array
    pressure_at_crossings: jax.Array
    psd: jax.Array
    open: jax.Array
    open_amplitude: jax.Array
    open_reversals: jax.Array


def zeros(n_levels: int, n_freq: int) -> BlockedSums:
    """Empty sums for ``n_levels`` bore levels and ``n_freq`` periodogram bins."""
    z = jnp.zeros(())
    return BlockedSums(
        time=z,
        periods=z,
        cycles=z,
        amplitude_hist=jnp.zeros(AMPLITUDE_BINS.size - 1),
        amplitude_sum=z,
        entries=z,
        entry_amplitude=z,
        entry_deceleration=z,
        dead_band=z,
        exits=jnp.zeros(len(VALVES)),
        entry_positions=jnp.zeros(n_levels),
        crossings=jnp.zeros(n_levels),
        pressure_at_crossings=jnp.zeros(n_levels),
        psd=jnp.zeros(n_freq),
        open=z,
        open_amplitude=z,
        open_reversals=z,
    )


def valve_drops(obs: dict):
    """(n, 4) pressure drops [Pa] across the valves A1, A2, B1, B2 in their flow direction (a valve
    is open where its drop is positive), from a model's observables."""
    p_a, p_b, p_hp, p_lp = obs["P_A"], obs["P_B"], obs["P_HP"], obs["P_LP"]
    return jnp.stack([p_a - p_hp, p_lp - p_a, p_b - p_hp, p_lp - p_b], axis=-1)


def open_valves(obs: dict):
    """(n, 4) whether each valve (:data:`VALVES`) is open: as the model reports it
    (``valves_open``, models with valve dynamics), otherwise where its pressure drop is positive."""
    if "valves_open" in obs:
        return jnp.asarray(obs["valves_open"], bool)
    return valve_drops(obs) > 0.0


def blocked_samples(obs: dict):
    """Per sample, whether no oil flows through the cylinder: the buoy stuck (models reporting
    ``stuck``, the incompressible one), otherwise all four valves shut."""
    if "stuck" in obs:
        return jnp.asarray(obs["stuck"], bool)
    return ~jnp.any(open_valves(obs), axis=-1)


def _acceleration(v, dt: float):
    """dV/dt at the samples: central differences inside, one-sided at the two ends."""
    inner = (v[2:] - v[:-2]) / (2.0 * dt)
    return jnp.concatenate([(v[1:2] - v[:1]) / dt, inner, (v[-1:] - v[-2:-1]) / dt])


def _per_sample(x, v, obs: dict, params: WEC, dt: float) -> dict:
    """What both :func:`fold_blocked` and :func:`periods` read at every sample: ``blocked``,
    ``spring`` (whether the model has an oil spring: one reporting ``stuck`` has no HFO, so its
    delta and cycles are 0), |dV/dt| ``accel`` [m/s^2], the distance from the spring's
    equilibrium ``delta`` [m] and the ``dead_band`` [m]."""
    body, cyl = params.body, params.cylinder
    spring = "stuck" not in obs
    spring_k = pto.chamber_stiffness(x, obs["P_A"], obs["P_B"], cyl, params.oil)
    accel = jnp.abs(_acceleration(v, dt))
    return dict(
        blocked=blocked_samples(obs),
        spring=spring,
        accel=accel,
        delta=(body.mass + body.added_mass_inf) * accel / (spring_k + body.hydrostatic_stiffness) * spring,
        dead_band=(obs["P_HP"] - obs["P_LP"]) * cyl.piston_area * (1.0 + cyl.area_ratio) / spring_k,
    )


def fold_blocked(
    sums: BlockedSums, x, v, obs: dict, in_window, segment_ok, params: WEC, dt: float, levels, at_levels: crossings.LevelCounts | None = None
) -> BlockedSums:
    """``sums`` plus one chunk of one realization: samples ``x``, ``v`` (n + 1,) every ``dt``
    [s], ``obs`` the model's observables there, ``in_window`` (n,) whether each interval
    between samples counts (statistics window, healthy solve). Interval k is blocked when both
    of its samples are; a period is a run of blocked intervals, carried over when the chunk's
    last interval is blocked (the next chunk's first sample is this chunk's last).
    ``at_levels``: ``crossings.level_counts(x, levels)``, if the caller has it (x finite)."""
    x, v, obs = jax.lax.stop_gradient((x, v, obs))
    n = x.shape[0] - 1
    q = _per_sample(x, v, obs, params, dt)
    blocked, spring, delta = q["blocked"], q["spring"], q["delta"]  # delta: (n + 1,)
    b = blocked[:-1] & blocked[1:] & in_window  # (n,) blocked intervals
    was_open = sums.open > 0
    before = jnp.concatenate([was_open[None], b[:-1]])
    entry = b & ~before
    exit_ = ~b & before & in_window  # interval k opens after a blocked interval k - 1 (not the window's end)
    seg = jnp.cumsum(entry)  # period index per interval; 0: the period carried in (if open)
    amp_k = jnp.where(b, jnp.maximum(delta[:-1], delta[1:]), 0.0)
    rev_k = (b & (v[:-1] * v[1:] < 0)).astype(jnp.float64) * spring
    ids = jnp.where(b, seg, n + 1)  # unblocked intervals go to a dropped segment
    amp = jax.ops.segment_max(amp_k, ids, num_segments=n + 2)[: n + 1]
    rev = jax.ops.segment_sum(rev_k, ids, num_segments=n + 2)[: n + 1]
    amp = amp.at[0].set(jnp.maximum(amp[0], jnp.where(was_open, sums.open_amplitude, 0.0)))
    rev = rev.at[0].add(jnp.where(was_open, sums.open_reversals, 0.0))
    amp = jnp.maximum(amp, 0.0)  # segment_max of an empty segment is -inf
    n_entries = seg[-1]
    still_open = b[-1]
    index = jnp.arange(n + 1)
    exists = (index >= jnp.where(was_open, 0, 1)) & (index <= n_entries)
    closed = exists & ~((index == n_entries) & still_open)
    edges = jnp.log10(jnp.asarray(AMPLITUDE_BINS))
    bins = jnp.clip(jnp.searchsorted(edges, jnp.log10(jnp.maximum(amp, 1e-30)), side="right") - 1, 0, edges.shape[0] - 2)
    hist = jnp.zeros(edges.shape[0] - 1).at[bins].add(closed.astype(jnp.float64))
    e = entry.astype(jnp.float64)
    opened = open_valves(obs)[1:] & exit_[:, None]  # the valves open at the end of each period
    p = jnp.maximum(obs["P_A"], obs["P_B"])
    x_safe = jnp.where(jnp.isfinite(x), x, 0.0)
    at_levels = crossings.level_counts(x_safe, levels) if at_levels is None else at_levels
    bw = b.astype(jnp.float64)
    omega = spectra.psd_frequencies(n, dt)
    gated = jnp.where(blocked[:-1] & in_window, v[:-1], 0.0)
    psd = jnp.where(omega > 0, spectra.segment_periodogram(gated, dt) / jnp.maximum(omega, 1e-300) ** 2, 0.0)
    last = jnp.where(still_open, n_entries, 0)
    count, psum = crossings.hard_crossings(x_safe, levels, weights=jnp.stack([bw, bw * 0.5 * (p[:-1] + p[1:])]), counts=at_levels)
    return BlockedSums(
        time=sums.time + dt * jnp.sum(bw),
        periods=sums.periods + jnp.sum(closed),
        cycles=sums.cycles + 0.5 * jnp.sum(jnp.where(closed, rev + spring, 0.0)),
        amplitude_hist=sums.amplitude_hist + hist,
        amplitude_sum=sums.amplitude_sum + jnp.sum(jnp.where(closed, amp, 0.0)),
        entries=sums.entries + jnp.sum(e),
        entry_amplitude=sums.entry_amplitude + jnp.sum(e * delta[:-1]),
        entry_deceleration=sums.entry_deceleration + jnp.sum(e * q["accel"][:-1]),
        dead_band=sums.dead_band + jnp.sum(e * q["dead_band"][:-1]),
        exits=sums.exits + jnp.sum(opened, axis=0),
        entry_positions=sums.entry_positions + _nearest_level_counts(x_safe[:-1], e, levels, at_levels.below[:-1]),
        crossings=sums.crossings + count,
        pressure_at_crossings=sums.pressure_at_crossings + psum,
        psd=sums.psd + psd * segment_ok,
        open=still_open.astype(jnp.float64),
        open_amplitude=jnp.where(still_open, amp[last], 0.0),
        open_reversals=jnp.where(still_open, rev[last], 0.0),
    )


def _nearest_level_counts(x, weights, levels, below):
    """sum of ``weights`` per level, each sample counted at the level nearest to it (levels
    strictly increasing); ``below``: how many levels lie below each sample
    (``crossings.level_counts(x, levels).below``)."""
    levels = jnp.asarray(levels)
    k = jnp.clip(below, 1, levels.shape[0] - 1)
    nearest = jnp.where(jnp.abs(x - levels[k - 1]) <= jnp.abs(x - levels[k]), k - 1, k)
    return jnp.zeros(levels.shape[0]).at[nearest].add(weights)


def predicted_crossing_rate(entry_rate, spacing: float, amplitude: float, cycles: float):
    """The crossing rate [1/s] per bore level inside blocked periods, predicted from the periods
    alone: a period of ``cycles`` HFO cycles sweeps the 2 ``amplitude`` [m] below (or above)
    where it started 2 ``cycles`` times, crossing each level inside that often, so
    kappa_blocked(c) = 2 cycles * 2 amplitude * rho(c), with rho(c) = ``entry_rate`` (periods
    started per second at the level) / ``spacing`` [m] the density of period starts along the
    bore [1/(s m)]."""
    return 4.0 * cycles * amplitude * np.asarray(entry_rate) / spacing


def histogram_median(hist, edges=AMPLITUDE_BINS) -> float:
    """The median of values binned in ``hist`` over ``edges`` (geometric interpolation within
    the bin that holds it); NaN for an empty histogram."""
    hist = np.asarray(hist, float)
    total = hist.sum()
    if total <= 0:
        return float("nan")
    cum = np.cumsum(hist)
    k = int(np.searchsorted(cum, 0.5 * total))
    below = cum[k - 1] if k > 0 else 0.0
    frac = (0.5 * total - below) / hist[k] if hist[k] > 0 else 0.0
    lo, hi = np.log10(edges[k]), np.log10(edges[k + 1])
    return float(10 ** (lo + frac * (hi - lo)))


def periods(ts, x, v, obs: dict, params: WEC) -> list[dict]:
    """Every blocked period of one sampled record, one dict each (numpy; for reading a record,
    e.g. ``wecjax.simulate``'s with :func:`wecjax.observables.along`, where :func:`fold_blocked`
    keeps only sums): ``start`` and ``duration`` [s], ``position`` (X at entry) [m],
    ``entry_deceleration`` |dV/dt| at entry [m/s^2], ``entry_amplitude`` (that over the oil
    spring, (m + A_inf) |dV/dt| / (K + S)) and ``amplitude`` (its largest in the period) [m],
    ``dead_band`` at entry [m], ``cycles`` ((velocity reversals + 1) / 2), ``ended_by`` (the
    valves open at its end, e.g. ``["A2"]``; ``[]`` if the record ends first). Periods are runs
    of blocked intervals, as in :func:`fold_blocked`."""
    ts, x, v = (np.asarray(a, float) for a in (ts, x, v))
    obs = {k: np.asarray(a) for k, a in obs.items()}
    q = {k: np.asarray(a) for k, a in _per_sample(jnp.asarray(x), jnp.asarray(v), obs, params, float(ts[1] - ts[0])).items()}
    spring, accel, delta, dead = bool(q["spring"]), q["accel"], q["delta"], q["dead_band"]
    b = q["blocked"][:-1] & q["blocked"][1:]
    valves = np.asarray(open_valves(obs))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], b.astype(int), [0]])))
    out = []
    for k0, k1 in zip(edges[::2], edges[1::2]):  # intervals k0 .. k1 - 1 are blocked
        reversals = int(np.sum(v[k0:k1] * v[k0 + 1 : k1 + 1] < 0)) * spring
        out.append(
            dict(
                start=float(ts[k0]),
                duration=float(ts[k1] - ts[k0]),
                position=float(x[k0]),
                entry_deceleration=float(accel[k0]),
                entry_amplitude=float(delta[k0]),
                amplitude=float(max(delta[k0 : k1 + 1].max(), 0.0)),
                dead_band=float(dead[k0]),
                cycles=0.5 * (reversals + spring),
                ended_by=[name for name, o in zip(VALVES, valves[k1 + 1]) if o] if k1 + 1 < ts.shape[0] else [],
            )
        )
    return out
