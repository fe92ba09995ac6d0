"""Designing for a site: the lifetime-wear objective over a site's sea states, and its study.

:class:`SiteObjective` is :class:`wecjax.design.WearObjective`'s counterpart for a site. Its
terms are those of the annual figures of :mod:`wecjax.site`, from soft counts: the smooth
maximum of the occurrence-weighted bore-wear profile, plus the weighted ring wear, plus a squared
hinge on the weighted mean power (the annual energy) below a target. The sea states run one after
another inside one compiled function (``jax.lax.map``), so the compile does not grow with their
number. Each sea state s has its own fixed keys ``fold_in(PRNGKey(seed), s)`` (common random
numbers across iterations, as :func:`wecjax.site.run_site` draws them). Gradients come through
:func:`wecjax.design.value_and_grad` (forward or reverse mode, chosen by the solver).

:func:`site_design_study` minimises it from the base machine at no less than a fraction of the
base machine's annual energy, then checks the best design and the base one with hard counts on
fresh realizations (the next seed), by :func:`wecjax.site.run_site`'s own combination. Cost:
one ensemble per sea state per iteration.
"""

from __future__ import annotations

import math
from typing import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import design as dsg
from . import montecarlo as mc
from . import wear
from .params import WEC
from .seastates import SeaStates
from .site import SECONDS_PER_YEAR, initial_hp_pressure, sea_state_keys, start_scale

__all__ = ["SiteObjective", "site_keys", "stacked_seas", "site_design_study", "site_elasticities", "REVERSE_FROM"]

# ``wecjax optimise --gradient auto`` uses reverse mode from this many free parameters on:
# forward mode was the cheaper at 1 and 3 free parameters, reverse mode at 7 (measured by
# benchmarks/site_gradient.py), and the switch sits between them.
REVERSE_FROM = 5


def stacked_seas(states: SeaStates, keep=None):
    """The sea states as one pytree with a leading sea-state axis (a SeaState with array Hs and
    Tp, or a MeasuredSea with one spectrum per row), for ``jax.lax.map``."""
    idx = np.arange(len(states)) if keep is None else np.flatnonzero(keep)
    seas = [states.sea(int(i)) for i in idx]
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack([jnp.asarray(v, jnp.float64) for v in leaves]), *seas)


def site_keys(seed: int, n_states: int, realizations: int, indices=None) -> jax.Array:
    """(sea states, realizations) keys, those of :func:`wecjax.site.sea_state_keys` stacked."""
    indices = range(n_states) if indices is None else indices
    return jnp.stack([sea_state_keys(seed, s, realizations) for s in indices])


class SiteObjective(eqx.Module):
    """The lifetime-wear objective of a site (see the module docstring); call it as
    ``obj(params, keys, solver)`` with keys from :func:`site_keys`.

    Attributes:
        seas: the simulated sea states, stacked (:func:`stacked_seas`).
        weights: their occurrence weights (those above a cut-out left out, so they may sum to < 1).
        start_scale: each sea state's :func:`wecjax.site.start_scale`, which scales the HP
            accumulator's start (:func:`wecjax.site.initial_hp_pressure`).
        levels: bore levels [m].
        settings: streaming settings (``soft_width`` set).
        penalty: how J weighs the occurrence-weighted bore profile, ring wear and power
            (:class:`wecjax.design.Penalty`).
        wear_params: Archard wear coefficient and ring thickness.
    """

    seas: object
    weights: jax.Array
    start_scale: jax.Array
    levels: tuple = eqx.field(static=True, converter=lambda x: tuple(float(v) for v in np.asarray(x)))
    settings: mc.StreamSettings = eqx.field(static=True)
    penalty: dsg.Penalty = eqx.field(static=True, default=dsg.Penalty())
    wear_params: wear.WearParameters = eqx.field(static=True, default=wear.WearParameters())

    def __check_init__(self):
        if self.settings.soft_width is None:
            raise ValueError("SiteObjective needs soft counts: StreamSettings(soft_width=...)")

    def terms(self, params: WEC, keys, solver):
        """Per sea state: soft bore profile [m/s], ring wear [m/s], mean power [W], failures."""

        def one(args):
            sea, k, scale = args
            p = eqx.tree_at(lambda q: q.hp.initial_pressure, params, initial_hp_pressure(params, scale))
            return dsg._sea_terms(p, sea, k, self, solver)

        return jax.lax.map(one, (self.seas, keys, self.start_scale))

    def __call__(self, params: WEC, keys, solver=None):
        bore, ring, power, failed = self.terms(params, keys, solver)
        w = self.weights
        profile = jnp.sum(w[:, None] * bore, axis=0)  # the occurrence-weighted bore profile [m/s]
        ring_w, power_w = jnp.sum(w * ring), jnp.sum(w * power)
        j, smax = self.penalty(profile, ring_w, power_w)
        aux = {
            "bore_wear_rate": profile,
            "bore_wear_smooth_peak": self.penalty.bore_ref * smax,
            "bore_wear_peak": jnp.max(profile),
            "ring_wear_rate": ring_w,
            "mean_power": power_w,
            "failed": jnp.sum(failed),
        }
        return j, aux


def _hard(params: WEC, states: SeaStates, keep, seed: int, realizations: int, levels, settings, solver) -> dict:
    """Annual peak bore wear [m/yr], ring wear [m/yr] and energy [MWh/yr] with hard counts, one
    ensemble per kept sea state (keys from ``seed``), as :func:`wecjax.site.run_site` computes
    and combines them."""
    from .site import SiteSettings, combine, sea_state_result, sea_state_sums

    site = SiteSettings(realizations=realizations, duration=settings.duration, t_start=settings.t_start, chunk=settings.chunk, seed=seed)
    solver = diffrax.Kvaerno3() if solver is None else solver  # None: the objective's diffrax path (wecjax.design)
    results = {}
    for i in np.flatnonzero(keep):
        arrays = sea_state_sums(params, site, states, int(i), levels, solver=solver)
        results[int(i)] = sea_state_result(mc.sums_from_arrays(arrays), levels)
    s = combine(states, site, results, levels, ~keep)
    return {
        k: s[k]
        for k in (
            "peak_annual_bore_wear",
            "peak_annual_bore_wear_ci",
            "peak_position",
            "annual_ring_wear",
            "annual_ring_wear_ci",
            "annual_energy_mwh",
            "annual_energy_mwh_ci",
            "n_failed",
        )
    }


def site_design_study(
    base: WEC,
    states: SeaStates,
    *,
    realizations: int = 4,
    seed: int = 0,
    settings: mc.StreamSettings = mc.StreamSettings(duration=300.0, t_start=100.0, chunk=50.0, soft_width=0.02),
    levels=None,
    iterations: int = 15,
    learning_rate: float = 0.05,
    power_fraction: float = 0.95,
    names=None,
    keep: str | None = None,
    ring_weight: float = 0.5,
    cut_out_hs: float | None = None,
    elasticities: bool = False,
    progress: Callable[[dict], None] | None = None,
    solver=None,
) -> dict:
    """Minimise the site's lifetime bore wear (plus ring wear) from ``base`` at no less than
    ``power_fraction`` of its annual energy; check on fresh realizations (``seed + 1``) with hard
    counts. Arguments as :func:`wecjax.design.design_study`; ``elasticities``: also d log J /
    d log p of the base design for every free parameter with 95 % intervals
    (:func:`site_elasticities`; 4 more gradients). Returns a JSON-ready dict."""
    start = dsg.Design.of(base, names, keep)
    levels = mc.default_levels(base, 0.05) if levels is None else levels
    kept = np.array([cut_out_hs is None or h <= cut_out_hs for h in states.hm0])
    if not kept.any():
        raise ValueError("every sea state is above the cut-out")
    idx = np.flatnonzero(kept)
    keys = site_keys(seed, len(states), realizations, idx)
    common = dict(
        seas=stacked_seas(states, kept),
        weights=jnp.asarray(states.weights[kept]),
        start_scale=jnp.asarray(start_scale(states.hm0[kept], states.tp[kept])),
        levels=levels,
        settings=settings,
    )
    probe = SiteObjective(**common)
    _, ref = eqx.filter_jit(lambda d: dsg.evaluate(d, keys, probe, base, solver=solver))(start)
    obj = SiteObjective(**common, penalty=dsg.reference_penalty(ref, power_fraction, ring_weight))
    sensitivity = site_elasticities(start, keys, obj, base, solver) if elasticities else None
    best, history = dsg.optimise(base, obj, keys, iterations=iterations, learning_rate=learning_rate, start=start, progress=progress, solver=solver)
    check = dict(seed=seed + 1, realizations=realizations, duration=settings.duration, t_start=settings.t_start)
    hard = lambda p: _hard(p, states, kept, seed + 1, realizations, levels, settings, solver)  # noqa: E731
    out = {
        "history": history,
        "design": {k: float(v) for k, v in best.physical().items()},
        "reference_design": {k: float(v) for k, v in start.physical().items()},
        "annual_energy_target_mwh": power_fraction * float(ref["mean_power"]) * 8766.0 / 1e6,
        "out_of_sample": {"best": hard(dsg.to_params(best, base)), "reference": hard(base), **check},
        "settings": {
            "n_sea_states": len(states),
            "simulated": int(kept.sum()),
            "cut_out_hs": cut_out_hs,
            "realizations": realizations,
            "seed": seed,
            "iterations": iterations,
            "learning_rate": learning_rate,
            "power_fraction": power_fraction,
            "free_parameters": list(start.u),
            "keep": keep,
            "ring_weight": ring_weight,
            "source": states.source,
        },
        "units": {
            "annual_energy_target_mwh": "MWh/yr",
            "out_of_sample": "peak_annual_bore_wear and annual_ring_wear m/yr, energy MWh/yr",
            "seconds_per_year": SECONDS_PER_YEAR,
        },
    }
    if sensitivity is not None:
        out["elasticities"] = sensitivity
    return out


def site_elasticities(design: dsg.Design, keys, obj: SiteObjective, base: WEC, solver, groups: int = 4) -> dict:
    """d log W / d log p for every design parameter, W the smooth peak of the site's annual bore
    wear (``obj`` without its ring and power terms), with a 95 % interval: the realizations
    split into ``groups`` batches, one gradient each (batch means, Student-t)."""
    import dataclasses

    from scipy import stats

    obj = dataclasses.replace(obj, penalty=dataclasses.replace(obj.penalty, ring_weight=0.0, power_weight=0.0))
    n = keys.shape[1]
    if n % groups or groups < 2:
        raise ValueError(f"the {n} realizations per sea state must split into {groups} >= 2 equal groups")
    step = eqx.filter_jit(lambda d, k: dsg.value_and_grad(d, k, obj, base, solver=solver))
    rows = []
    for g in range(groups):
        (j, _), grad = step(design, keys[:, g * (n // groups) : (g + 1) * (n // groups)])
        dlog = design.log_derivative()
        rows.append({k: float(grad.u[k]) / float(dlog[k]) / float(j) for k in design.u})
    out = {}
    t = stats.t.ppf(0.975, groups - 1)
    for k in design.u:
        v = np.array([r[k] for r in rows])
        out[k] = {"elasticity": float(v.mean()), "ci": float(t * v.std(ddof=1) / math.sqrt(groups))}
    return out
