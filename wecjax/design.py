"""Design parameters, a differentiable Archard wear objective, and its optimisation with optax.

Design parameters (:data:`DESIGN_BOUNDS`) live in unconstrained coordinates u; the physical
value is ``exp(log lo + (log hi - log lo) sigmoid(u))``, strictly inside (lo, hi) for every
real u, so an optimiser can never produce an impossible machine (a negative volume, an end
stop beyond the cylinder, a pre-charge above the HP operating pressure): the solver only ever
sees a valid one. Log-space because every parameter is a positive scale.

The objective (:class:`WearObjective`) is built from the *soft* sums of
:func:`wecjax.montecarlo.wear_statistics`, averaged over a fixed ensemble of sea realizations
(common random numbers: the same keys at every iteration) and optionally over several sea
states with weights:

    J = smoothmax_X(bore wear rate(X) / bore_ref) + w_ring ring wear / ring_ref
        + w_power softplus((P_target - P) / P_scale)^2

with the smooth maximum tau logsumexp(./tau). Gradients are reverse mode through the chunked
diffrax solves (RecursiveCheckpointAdjoint inside each chunk; the chunk scan's body is
rematerialised, so memory grows with the number of chunks only by one carried state each).
"""

from __future__ import annotations

import math
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import montecarlo as mc
from . import wear
from .params import WEC
from .waves import SeaState, realize

__all__ = ["DESIGN_BOUNDS", "Design", "to_params", "WearObjective", "evaluate", "optimise", "design_study"]

# name: (lower, upper, unit, path in WEC)
DESIGN_BOUNDS: dict[str, tuple[float, float, str, str]] = {
    "half_length": (1.0, 4.0, "m", "cylinder.half_length"),
    "volume": (0.05, 0.25, "m^3", "cylinder.volume"),
    "area_ratio": (0.5, 0.95, "-", "cylinder.area_ratio"),
    "valve_diameter": (0.02, 0.1, "m", "valve.diameter"),
    "generator_damping": (2.0, 200.0, "N m s/rad", "motor.generator_damping"),
    "hp_precharge": (2e6, 15e6, "Pa", "hp.precharge_pressure"),
    "hp_gas_volume": (0.5, 10.0, "m^3", "hp.gas_volume"),
}

END_STOP_MARGIN = 0.5  # x_end = L - 0.5 m, as in the reference


class Design(eqx.Module):
    """Unconstrained design coordinates, one scalar per entry of :data:`DESIGN_BOUNDS`."""

    u: dict

    def physical(self) -> dict:
        """{name: value} in SI units, strictly inside the bounds."""
        out = {}
        for name, (lo, hi, _, _) in DESIGN_BOUNDS.items():
            s = jax.nn.sigmoid(self.u[name])
            out[name] = jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * s)
        return out

    @classmethod
    def from_physical(cls, values: dict) -> "Design":
        """The coordinates of given physical values (each must lie strictly inside its bounds)."""
        u = {}
        for name, (lo, hi, _, _) in DESIGN_BOUNDS.items():
            v = float(values[name])
            if not lo < v < hi:
                raise ValueError(f"design parameter {name} = {v} is outside its bounds ({lo}, {hi})")
            s = (math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo))
            u[name] = jnp.asarray(math.log(s / (1.0 - s)))
        return cls(u=u)

    @classmethod
    def of(cls, params: WEC) -> "Design":
        """The design coordinates of a machine."""
        values = {}
        for name, (_, _, _, path) in DESIGN_BOUNDS.items():
            obj = params
            for part in path.split("."):
                obj = getattr(obj, part)
            values[name] = float(obj)
        return cls.from_physical(values)


def to_params(design: Design, base: WEC) -> WEC:
    """The machine ``base`` with the design's values; the end stop follows the cylinder
    (x_end = L - 0.5 m) and the initial HP pressure stays above the pre-charge."""
    v = design.physical()
    p = base
    for name, (_, _, _, path) in DESIGN_BOUNDS.items():
        parts = path.split(".")
        p = eqx.tree_at(lambda q, parts=parts: getattr(getattr(q, parts[0]), parts[1]), p, v[name])
    p = eqx.tree_at(lambda q: q.end_stop.x_end, p, v["half_length"] - END_STOP_MARGIN)
    p = eqx.tree_at(lambda q: q.hp.initial_pressure, p, jnp.maximum(base.hp.initial_pressure, 1.05 * v["hp_precharge"]))
    return p


class WearObjective(eqx.Module):
    """The scalar objective; all fields static but the references.

    Attributes:
        sea_states, weights: the sea states and their weights (summing to 1).
        levels: bore levels [m] for the wear profile.
        settings: streaming settings (``soft_width`` must be set).
        power_target [W], power_scale [W], power_weight: the power penalty.
        ring_weight: weight of the normalised ring wear.
        temperature: of the smooth maximum, relative to the normalised profile (~1).
        bore_ref [m/s], ring_ref [m/s]: normalisation (e.g. the reference design's values).
        wear_params: Archard wear coefficient and ring thickness.
    """

    sea_states: tuple
    weights: tuple = eqx.field(static=True, converter=lambda w: tuple(float(x) for x in w))
    levels: tuple = eqx.field(static=True, converter=lambda x: tuple(float(v) for v in np.asarray(x)))
    settings: mc.StreamSettings = eqx.field(static=True)
    power_target: float = eqx.field(static=True, default=0.0)
    power_scale: float = eqx.field(static=True, default=1e4)
    power_weight: float = eqx.field(static=True, default=10.0)
    ring_weight: float = eqx.field(static=True, default=0.5)
    temperature: float = eqx.field(static=True, default=0.02)
    bore_ref: float = eqx.field(static=True, default=1e-14)
    ring_ref: float = eqx.field(static=True, default=1e-11)
    wear_params: wear.WearParameters = eqx.field(static=True, default=wear.WearParameters())

    def __check_init__(self):
        if self.settings.soft_width is None:
            raise ValueError("WearObjective needs soft counts: StreamSettings(soft_width=...)")
        if len(self.sea_states) != len(self.weights) or not self.sea_states:
            raise ValueError("one weight per sea state, at least one sea state")


def _sea_terms(params: WEC, sea: SeaState, keys, obj: WearObjective):
    sums = jax.vmap(lambda k: mc.wear_statistics(params, realize(k, sea), jnp.asarray(obj.levels), settings=obj.settings))(keys)
    bore = jnp.mean(wear.bore_wear_rate(sums.soft_pressure_at_crossings, sums.time[:, None], obj.wear_params), axis=0)  # [m/s] per level
    ring = jnp.mean(wear.ring_wear_rate(sums.ring, sums.time, obj.wear_params))
    power = jnp.mean(sums.energy / sums.time)
    failed = jnp.sum(sums.result != 0)
    return bore, ring, power, failed


def evaluate(design: Design, keys, obj: WearObjective, base: WEC):
    """J and a dict of its parts (bore profile, smooth peak, ring wear, power, failures)."""
    params = to_params(design, base)
    j = 0.0
    aux = {"bore_wear_rate": 0.0, "ring_wear_rate": 0.0, "mean_power": 0.0, "failed": 0}
    for sea, w in zip(obj.sea_states, obj.weights):
        bore, ring, power, failed = _sea_terms(params, sea, keys, obj)
        b = bore / obj.bore_ref
        smax = obj.temperature * jax.nn.logsumexp(b / obj.temperature)
        shortfall = jax.nn.softplus((obj.power_target - power) / obj.power_scale)
        j = j + w * (smax + obj.ring_weight * ring / obj.ring_ref + obj.power_weight * shortfall**2)
        aux["bore_wear_rate"] = aux["bore_wear_rate"] + w * bore
        aux["ring_wear_rate"] = aux["ring_wear_rate"] + w * ring
        aux["mean_power"] = aux["mean_power"] + w * power
        aux["failed"] = aux["failed"] + failed
    aux["bore_wear_peak"] = obj.bore_ref * jnp.max(aux["bore_wear_rate"] / obj.bore_ref)
    return j, aux


def optimise(
    base: WEC,
    obj: WearObjective,
    keys,
    *,
    iterations: int = 20,
    learning_rate: float = 0.05,
    start: Design | None = None,
    progress: Callable[[dict], None] | None = None,
):
    """Adam with a cosine-decayed learning rate on the design coordinates.

    Returns (best design, history): history is a list of {iteration, objective, design,
    bore_wear_peak, ring_wear_rate, mean_power, failed}. An iterate whose ensemble had a failed
    solve is recorded but never chosen as best.
    """
    design = Design.of(base) if start is None else start
    schedule = optax.cosine_decay_schedule(learning_rate, max(iterations, 1), alpha=0.1)
    opt = optax.adam(schedule)
    state = opt.init(design)
    step = eqx.filter_jit(eqx.filter_value_and_grad(lambda d: evaluate(d, keys, obj, base), has_aux=True))
    history, best, best_j = [], design, math.inf
    for it in range(iterations + 1):
        (j, aux), grads = step(design)
        record = {
            "iteration": it,
            "objective": float(j),
            "design": {k: float(v) for k, v in design.physical().items()},
            "bore_wear_peak": float(aux["bore_wear_peak"]),
            "ring_wear_rate": float(aux["ring_wear_rate"]),
            "mean_power": float(aux["mean_power"]),
            "failed": int(aux["failed"]),
        }
        history.append(record)
        if progress is not None:
            progress(record)
        if record["failed"] == 0 and np.isfinite(record["objective"]) and record["objective"] < best_j:
            best, best_j = design, record["objective"]
        if it == iterations:
            break
        updates, state = opt.update(grads, state, design)
        design = eqx.apply_updates(design, updates)
    return best, history


def design_study(
    base: WEC,
    *,
    sea: SeaState = SeaState(4.25, 9.5),
    realizations: int = 4,
    seed: int = 0,
    settings: mc.StreamSettings = mc.StreamSettings(duration=300.0, t_start=100.0, chunk=50.0, soft_width=0.02),
    levels=None,
    iterations: int = 15,
    learning_rate: float = 0.05,
    power_fraction: float = 0.95,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Minimise bore wear from the reference design at >= ``power_fraction`` of its power.

    The reference design fixes the normalisation (bore_ref = its smooth wear peak, ring_ref =
    its ring wear) and the power target. The best design and the reference are then compared
    on the same realizations with hard counts. Returns a JSON-ready dict.
    """
    levels = mc.default_levels(base, 0.05) if levels is None else levels
    keys = jax.random.split(jax.random.PRNGKey(seed), realizations)
    probe = WearObjective(sea_states=(sea,), weights=(1.0,), levels=levels, settings=settings)
    _, ref_aux = eqx.filter_jit(lambda d: evaluate(d, keys, probe, base))(Design.of(base))
    obj = WearObjective(
        sea_states=(sea,), weights=(1.0,), levels=levels, settings=settings,
        power_target=power_fraction * float(ref_aux["mean_power"]), power_scale=0.02 * float(ref_aux["mean_power"]),
        bore_ref=float(ref_aux["bore_wear_peak"]), ring_ref=float(ref_aux["ring_wear_rate"]),
    )
    best, history = optimise(base, obj, keys, iterations=iterations, learning_rate=learning_rate, progress=progress)

    def hard(params):
        sums = mc.ensemble_statistics(params, sea, keys, jnp.asarray(levels), settings=settings)
        r = mc.monte_carlo(jax.device_get(sums), levels)
        return {"bore_wear_peak": float(np.max(r["bore_wear_rate"])), "ring_wear_rate": float(r["ring_wear_rate"]),
                "mean_power": float(r["mean_power"]), "n_failed": r["n_failed"]}

    best_params = to_params(best, base)
    return {
        "history": history,
        "design": {k: float(v) for k, v in best.physical().items()},
        "reference_design": {k: float(v) for k, v in Design.of(base).physical().items()},
        **hard(best_params),
        "reference": hard(base),
        "power_target": obj.power_target,
        "units": {k: u for k, (_, _, u, _) in DESIGN_BOUNDS.items()} | {"bore_wear_peak": "m/s", "ring_wear_rate": "m/s", "mean_power": "W"},
        "settings": {"hs": float(sea.hs), "tp": float(sea.tp), "realizations": realizations, "seed": seed,
                     "duration": settings.duration, "t_start": settings.t_start, "iterations": iterations,
                     "learning_rate": learning_rate, "power_fraction": power_fraction},
    }
