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
        + w_power max(0, (P_target - P) / P_scale)^2

with the smooth maximum tau logsumexp(./tau). The power penalty is a squared hinge: exactly
zero (with zero gradient) at or above the target, so a feasible design is judged on wear
alone, and continuously differentiable. (A squared softplus, used first, charged the
reference design 4.8 at P = P_target; Adam's momentum from that gradient then carried the
iterates far past the target for about 10 iterations, raising power and wear together.)

Gradients (:func:`value_and_grad`) come one of three ways, chosen by the solver:

* ``solver=None`` (or a diffrax solver): reverse mode through the chunked diffrax solves
  (``wecjax.adjoint.ReplayAdjoint`` inside each chunk; the chunk scan's body is rematerialised, so
  memory grows with the number of chunks only by one carried state each);
* ``solver=wecjax.fused.presets.OPTIMISE`` (a :class:`wecjax.fused.FusedSolver`): forward mode through the fused ensemble solver, one
  tangent per design coordinate pushed through the same loop as the solution (``jax.jacfwd``).
  With several local devices (``jax_num_cpu_devices``; ``wecjax optimise --devices``) and a
  number of realizations they divide, each device takes an equal share of the realizations
  (:func:`wecjax.montecarlo.sharded_ensemble_statistics`).
  The step sizes and the Newton matrices are held fixed under differentiation, so this is the
  exact derivative of the discrete solution along its step sequence, as with diffrax. It
  stores nothing per step, so memory does not grow with the duration at all, and its cost
  grows with the number of design coordinates (the performance page has what it costs);
* ``solver=wecjax.fused.presets.OPTIMISE_REVERSE`` (``differentiation=Reverse()``) (``wecjax optimise
  --gradient reverse``): reverse mode through the fused solver, by its discrete adjoint over the
  recorded accepted steps (one backward pass whatever the number of coordinates; the same
  devices split as above). It differentiates the same discrete map as forward mode, and the
  two agree to the solver's step-sequence noise. It pays from about five coordinates on
  (``wecjax.site_design.REVERSE_FROM``).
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
from .fused import FusedSolver
from .config import resize_cylinder
from .params import WEC
from .waves import SeaState, realize

__all__ = ["DESIGN_BOUNDS", "Design", "to_params", "Penalty", "reference_penalty", "WearObjective", "evaluate", "value_and_grad", "optimise", "design_study"]

# The design parameters, by their dotted paths in WEC: (lower, upper, unit).
DESIGN_BOUNDS: dict[str, tuple[float, float, str]] = {
    "cylinder.half_length": (1.0, 4.0, "m"),
    "cylinder.volume": (0.05, 0.25, "m^3"),
    "cylinder.area_ratio": (0.5, 0.95, "-"),
    "valve.diameter": (0.02, 0.1, "m"),
    "motor.generator_damping": (2.0, 200.0, "N m s/rad"),
    "hp.precharge_pressure": (2e6, 15e6, "Pa"),
    "hp.gas_volume": (0.5, 10.0, "m^3"),
}
_SIZE = ("cylinder.half_length", "cylinder.volume")  # these go through resize_cylinder

END_STOP_MARGIN = 0.5  # x_end = L - 0.5 m, as in the reference


class Design(eqx.Module):
    """Unconstrained design coordinates: one scalar per free parameter of :data:`DESIGN_BOUNDS`.

    Attributes:
        u: {dotted path: coordinate}; the parameters not named keep the base machine's values.
        keep: how the rest of the machine follows a new cylinder (L, V), as in
            :func:`wecjax.config.resize_cylinder`: None (nothing follows), "force" (constant
            machinery force: R_g, HP pre-charge and pressure scale with the piston area) or
            "pressure". With "force" or "pressure" the generator and pre-charge are set by the
            cylinder and cannot be design parameters too.
    """

    u: dict
    keep: str | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        unknown = set(self.u) - set(DESIGN_BOUNDS)
        if unknown:
            raise ValueError(f"unknown design parameters {sorted(unknown)}; known: {list(DESIGN_BOUNDS)}")
        if self.keep not in (None, "force", "pressure"):
            raise ValueError(f"keep must be None, 'force' or 'pressure', got {self.keep!r}")
        if self.keep is not None:
            clash = {"motor.generator_damping", "hp.precharge_pressure"} & set(self.u)
            if clash:
                raise ValueError(f"with keep={self.keep!r} the cylinder sets {sorted(clash)}; leave them out of the design")

    def physical(self) -> dict:
        """{name: value} in SI units, strictly inside the bounds."""
        out = {}
        for name, u in self.u.items():
            lo, hi = DESIGN_BOUNDS[name][:2]
            out[name] = jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * jax.nn.sigmoid(u))
        return out

    def log_derivative(self) -> dict:
        """{name: d log p / d u} = (log hi - log lo) sigmoid(u) (1 - sigmoid(u)): turns a
        gradient in u into an elasticity (divide by f) or a gradient in p (divide by p)."""
        out = {}
        for name, u in self.u.items():
            lo, hi = DESIGN_BOUNDS[name][:2]
            s = jax.nn.sigmoid(u)
            out[name] = (math.log(hi) - math.log(lo)) * s * (1.0 - s)
        return out

    @classmethod
    def from_physical(cls, values: dict, keep: str | None = None) -> "Design":
        """The coordinates of given physical values (each must lie strictly inside its bounds)."""
        u = {}
        for name, v in values.items():
            if name not in DESIGN_BOUNDS:
                raise ValueError(f"unknown design parameter {name!r}; known: {list(DESIGN_BOUNDS)}")
            lo, hi = DESIGN_BOUNDS[name][:2]
            v = float(v)
            if not lo < v < hi:
                raise ValueError(f"design parameter {name} = {v} is outside its bounds ({lo}, {hi})")
            s = (math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo))
            u[name] = jnp.asarray(math.log(s / (1.0 - s)))
        return cls(u=u, keep=keep)

    @classmethod
    def of(cls, params: WEC, names=None, keep: str | None = None) -> "Design":
        """The design coordinates of a machine, for the parameters ``names`` (default: all)."""
        names = list(DESIGN_BOUNDS) if names is None else list(names)
        return cls.from_physical({name: float(_get(params, name)) for name in names}, keep=keep)


def _get(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def to_params(design: Design, base: WEC) -> WEC:
    """The machine ``base`` with the design's values.

    A new cylinder goes through :func:`wecjax.config.resize_cylinder` with ``design.keep``, so
    the end stop follows it (x_end = L - 0.5 m); the initial HP pressure stays at or above
    1.05 x the pre-charge.
    """
    v = design.physical()
    p = base
    if any(name in v for name in _SIZE):
        length, volume = (v.get(name, _get(base, name)) for name in _SIZE)
        p = resize_cylinder(p, length, volume, keep=design.keep, end_stop_margin=END_STOP_MARGIN)
    for name, value in v.items():
        if name in _SIZE:
            continue
        parts = name.split(".")
        p = eqx.tree_at(lambda q, parts=parts: getattr(getattr(q, parts[0]), parts[1]), p, value)
    if "hp.precharge_pressure" in v:
        p = eqx.tree_at(lambda q: q.hp.initial_pressure, p, jnp.maximum(p.hp.initial_pressure, 1.05 * v["hp.precharge_pressure"]))
    return p


class Penalty(eqx.Module):
    """How J weighs a bore-wear profile, ring wear and a power shortfall (all static): the module
    docstring's J, for :class:`WearObjective` and :class:`wecjax.site_design.SiteObjective` alike.

    Attributes:
        power_target: the power [W] below which J is penalised.
        power_scale: the shortfall's scale [W]; power_weight: its weight.
        ring_weight: weight of the normalised ring wear.
        temperature: of the smooth maximum, relative to the normalised profile (~1).
        bore_ref: normalisation of the bore profile [m/s] (e.g. the reference design's peak).
        ring_ref: normalisation of the ring wear [m/s].
    """

    power_target: float = eqx.field(static=True, default=0.0)
    power_scale: float = eqx.field(static=True, default=1e4)
    power_weight: float = eqx.field(static=True, default=10.0)
    ring_weight: float = eqx.field(static=True, default=0.5)
    temperature: float = eqx.field(static=True, default=0.02)
    bore_ref: float = eqx.field(static=True, default=1e-14)
    ring_ref: float = eqx.field(static=True, default=1e-11)

    def __call__(self, bore, ring, power):
        """(J, the smooth peak of bore / bore_ref) of a bore-wear profile [m/s], ring wear [m/s]
        and mean power [W]."""
        smax = self.temperature * jax.nn.logsumexp(bore / self.bore_ref / self.temperature)
        shortfall = jnp.maximum((self.power_target - power) / self.power_scale, 0.0)
        return smax + self.ring_weight * ring / self.ring_ref + self.power_weight * shortfall**2, smax


def reference_penalty(ref: dict, power_fraction: float, ring_weight: float) -> Penalty:
    """The penalty of a design study from its reference design's evaluation ``ref`` (its mean
    power, bore-wear peak and ring wear): the power target at ``power_fraction`` of the
    reference's, its scale 2 % of it, and the reference's wear as the normalisation."""
    power = float(ref["mean_power"])
    return Penalty(
        power_target=power_fraction * power,
        power_scale=0.02 * power,
        bore_ref=float(ref["bore_wear_peak"]),
        ring_ref=float(ref["ring_wear_rate"]),
        ring_weight=ring_weight,
    )


class WearObjective(eqx.Module):
    """The scalar objective; all fields static but the references.

    Attributes:
        sea_states, weights: the sea states and their weights (summing to 1).
        levels: bore levels [m] for the wear profile.
        settings: streaming settings (``soft_width`` must be set).
        penalty: how J weighs bore wear, ring wear and power (:class:`Penalty`).
        wear_params: Archard wear coefficient and ring thickness.
    """

    sea_states: tuple
    weights: tuple = eqx.field(static=True, converter=lambda w: tuple(float(x) for x in w))
    levels: tuple = eqx.field(static=True, converter=lambda x: tuple(float(v) for v in np.asarray(x)))
    settings: mc.StreamSettings = eqx.field(static=True)
    penalty: Penalty = eqx.field(static=True, default=Penalty())
    wear_params: wear.WearParameters = eqx.field(static=True, default=wear.WearParameters())

    def __check_init__(self):
        if self.settings.soft_width is None:
            raise ValueError("WearObjective needs soft counts: StreamSettings(soft_width=...)")
        if len(self.sea_states) != len(self.weights) or not self.sea_states:
            raise ValueError("one weight per sea state, at least one sea state")

    def __call__(self, params: WEC, keys, solver=None):
        """J and a dict of its parts: the bore profile, its peak and its smooth peak [m/s] (the
        term J uses, times bore_ref), ring wear, power, failures; each weighted over sea states."""
        j = 0.0
        aux = {"bore_wear_rate": 0.0, "bore_wear_smooth_peak": 0.0, "ring_wear_rate": 0.0, "mean_power": 0.0, "failed": 0}
        for sea, w in zip(self.sea_states, self.weights):
            bore, ring, power, failed = _sea_terms(params, sea, keys, self, solver)
            j_sea, smax = self.penalty(bore, ring, power)
            j = j + w * j_sea
            aux["bore_wear_rate"] = aux["bore_wear_rate"] + w * bore
            aux["bore_wear_smooth_peak"] = aux["bore_wear_smooth_peak"] + w * self.penalty.bore_ref * smax
            aux["ring_wear_rate"] = aux["ring_wear_rate"] + w * ring
            aux["mean_power"] = aux["mean_power"] + w * power
            aux["failed"] = aux["failed"] + failed
        bore_ref = self.penalty.bore_ref
        aux["bore_wear_peak"] = bore_ref * jnp.max(aux["bore_wear_rate"] / bore_ref)
        return j, aux


def _sea_terms(params: WEC, sea: SeaState, keys, obj: WearObjective, solver):
    if isinstance(solver, FusedSolver):
        # One share of the realizations per local device when they divide evenly (every core;
        # see montecarlo.sharded_ensemble_statistics), else the whole ensemble as one fused solve.
        n = jax.local_device_count()
        statistics = mc.sharded_ensemble_statistics if n > 1 and keys.shape[0] % n == 0 else mc.ensemble_statistics
        sums = statistics(params, sea, keys, jnp.asarray(obj.levels), settings=obj.settings, solver=solver)
    else:
        sums = jax.vmap(lambda k: mc.wear_statistics(params, realize(k, sea), jnp.asarray(obj.levels), settings=obj.settings, solver=solver))(keys)
    bore = jnp.mean(wear.bore_wear_rate(sums.soft_pressure_at_crossings, sums.time[:, None], obj.wear_params), axis=0)  # [m/s] per level
    ring = jnp.mean(wear.ring_wear_rate(sums.ring, sums.time, obj.wear_params))
    power = jnp.mean(sums.energy / sums.time)
    failed = jnp.sum(sums.result != 0)
    return bore, ring, power, failed


def evaluate(design: Design, keys, obj, base: WEC, solver: FusedSolver | None = None):
    """J and a dict of its parts for the machine ``base`` with ``design``: ``obj(params, keys,
    solver)`` (a :class:`WearObjective`, or :class:`wecjax.site_design.SiteObjective` for a
    site's lifetime wear).

    ``solver``: None (diffrax Kvaerno3, one solve per realization, vmapped) or a
    :class:`wecjax.fused.FusedSolver` (the whole ensemble in fused solves of up to
    ``solve_length`` seconds each)."""
    return obj(to_params(design, base), keys, solver)


def value_and_grad(design: Design, keys, obj: WearObjective, base: WEC, solver: FusedSolver | None = None):
    """((J, aux), dJ/du) for :func:`evaluate`; the gradient has the structure of ``design``.

    With ``solver=None`` by reverse mode through the diffrax solves; with a
    :class:`wecjax.fused.FusedSolver` by forward mode (``jax.jacfwd``, one tangent per design
    coordinate) through the fused solver, or, with ``FusedSolver(differentiation=Reverse())``, by
    its discrete adjoint (reverse mode over the recorded accepted steps; one backward pass
    whatever the number of coordinates). Jit it (``eqx.filter_jit``).
    """
    f = lambda d: evaluate(d, keys, obj, base, solver=solver)  # noqa: E731
    if isinstance(solver, FusedSolver) and not solver.reverse:

        def j_and_all(d):  # jacfwd differentiates J and passes (J, aux) through untouched
            out = f(d)
            return out[0], out

        grads, out = jax.jacfwd(j_and_all, has_aux=True)(design)
        return out, grads
    return eqx.filter_value_and_grad(f, has_aux=True)(design)


def optimise(
    base: WEC,
    obj: WearObjective,
    keys,
    *,
    iterations: int = 20,
    learning_rate: float = 0.05,
    start: Design | None = None,
    progress: Callable[[dict], None] | None = None,
    solver: FusedSolver | None = None,
):
    """Adam with a cosine-decayed learning rate on the design coordinates.

    Returns (best design, history): history is a list of {iteration, objective, design,
    bore_wear_peak, ring_wear_rate, mean_power, feasible, failed}. The best design is the
    iterate with the lowest objective among the feasible ones (mean power >= the target, no
    failed solve); if no iterate is feasible, the lowest objective among those without
    failures.

    ``solver``: see :func:`value_and_grad`. ``iterations=0`` evaluates the start without
    differentiating (one forward solve of the ensemble).

    Start from a feasible design: at an infeasible start the penalty's gradient dwarfs the
    wear terms, and Adam's moment estimates carry that for many iterations.
    """
    # Every iterate as plain float64 arrays on the default device: the start's coordinates are
    # weakly typed and Adam's updates are not, and the updates come out of the sharded solves
    # with the devices' mesh in their types, so each change of either compiled the step again
    # (measured: a second compile at the first update, 14-20 s on 2 x 10 s).
    plain = lambda d: jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a, np.float64)), d)  # noqa: E731
    design = plain(Design.of(base) if start is None else start)
    schedule = optax.cosine_decay_schedule(learning_rate, max(iterations, 1), alpha=0.1)
    opt = optax.adam(schedule)
    state = opt.init(design)
    if iterations:
        step = eqx.filter_jit(lambda d: value_and_grad(d, keys, obj, base, solver=solver))
    else:  # the start alone: nothing to differentiate
        step = eqx.filter_jit(lambda d: (evaluate(d, keys, obj, base, solver=solver), None))
    history, best, best_key = [], design, (False, -math.inf)
    for it in range(iterations + 1):
        (j, aux), grads = step(design)
        if np.isfinite(float(j)) and not all(np.isfinite(float(g)) for g in jax.tree_util.tree_leaves(grads)):
            hint = " (the record of accepted steps overflowed: raise Reverse.record_per_sample)" if isinstance(solver, FusedSolver) and solver.reverse else ""
            raise ValueError(f"the objective's gradient is not finite at iteration {it} although the objective is{hint}")
        record = {
            "iteration": it,
            "objective": float(j),
            "design": {k: float(v) for k, v in design.physical().items()},
            "bore_wear_peak": float(aux["bore_wear_peak"]),
            "ring_wear_rate": float(aux["ring_wear_rate"]),
            "mean_power": float(aux["mean_power"]),
            "feasible": bool(float(aux["mean_power"]) >= obj.penalty.power_target),
            "failed": int(aux["failed"]),
        }
        history.append(record)
        if progress is not None:
            progress(record)
        key = (record["feasible"], -record["objective"])
        if record["failed"] == 0 and np.isfinite(record["objective"]) and key > best_key:
            best, best_key = design, key
        if it == iterations:
            break
        updates, state = opt.update(grads, state, design)
        design = plain(eqx.apply_updates(design, updates))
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
    names=None,
    keep: str | None = None,
    ring_weight: float = 0.5,
    progress: Callable[[dict], None] | None = None,
    solver: FusedSolver | None = None,
) -> dict:
    """Minimise bore wear from the reference design at >= ``power_fraction`` of its power.

    The reference design fixes the normalisation (bore_ref = its smooth wear peak, ring_ref =
    its ring wear) and the power target. The best design and the reference are then compared
    on the same realizations with hard counts. ``names`` picks the free parameters (default:
    all) and ``keep`` how the machine follows the cylinder (see :class:`Design`), ``solver``
    the solver of every solve and so the gradient mode (see :func:`value_and_grad`). Returns a
    JSON-ready dict.
    """
    start = Design.of(base, names, keep)
    levels = mc.default_levels(base, 0.05) if levels is None else levels
    keys = jax.random.split(jax.random.PRNGKey(seed), realizations)
    probe = WearObjective(sea_states=(sea,), weights=(1.0,), levels=levels, settings=settings)
    _, ref_aux = eqx.filter_jit(lambda d: evaluate(d, keys, probe, base, solver=solver))(start)
    obj = WearObjective(
        sea_states=(sea,),
        weights=(1.0,),
        levels=levels,
        settings=settings,
        penalty=reference_penalty(ref_aux, power_fraction, ring_weight),
    )
    best, history = optimise(base, obj, keys, iterations=iterations, learning_rate=learning_rate, start=start, progress=progress, solver=solver)

    def hard(params):
        sums = mc.ensemble_statistics(params, sea, keys, jnp.asarray(levels), settings=settings, solver=solver)
        r = mc.monte_carlo(jax.device_get(sums), levels)
        return {
            "bore_wear_peak": float(np.max(r["bore_wear_rate"])),
            "ring_wear_rate": float(r["ring_wear_rate"]),
            "mean_power": float(r["mean_power"]),
            "n_failed": r["n_failed"],
        }

    best_params = to_params(best, base)
    return {
        "history": history,
        "design": {k: float(v) for k, v in best.physical().items()},
        "reference_design": {k: float(v) for k, v in start.physical().items()},
        **hard(best_params),
        "reference": hard(base),
        "power_target": obj.penalty.power_target,
        "units": {k: u for k, (_, _, u) in DESIGN_BOUNDS.items()} | {"bore_wear_peak": "m/s", "ring_wear_rate": "m/s", "mean_power": "W"},
        "settings": {
            "hs": float(sea.hs),
            "tp": float(sea.tp),
            "realizations": realizations,
            "seed": seed,
            "duration": settings.duration,
            "t_start": settings.t_start,
            "iterations": iterations,
            "learning_rate": learning_rate,
            "power_fraction": power_fraction,
            "free_parameters": list(start.u),
            "keep": keep,
            "ring_weight": ring_weight,
            "solver": "fused" if isinstance(solver, FusedSolver) else "diffrax",
            "valves": type(solver.newton.valves).__name__ if isinstance(solver, FusedSolver) and solver.newton.valves is not None else None,
            "differentiation": ("reverse" if solver.reverse else "forward") if isinstance(solver, FusedSolver) else "reverse",
            "method": solver.method if isinstance(solver, FusedSolver) else "Kvaerno3 (diffrax)",
        },
    }
