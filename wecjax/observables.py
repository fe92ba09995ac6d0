"""Quantities derived from a solved trajectory (pure functions of a :class:`Solution`).

The model defines what it can report at one instant (``model.observables``: pressures,
forces, power); here those are evaluated along whole trajectories and reduced to the summary
figures the command line prints. Wear and crossing statistics build on these.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .model import AbstractModel
from .params import WEC
from .simulate import Solution
from .waves import ExcitationHistory

__all__ = ["along", "summary"]


def along(model: AbstractModel, sol: Solution, params: WEC, excitation: ExcitationHistory) -> dict:
    """``model.observables`` at every saved time: dict of arrays shaped like ``sol.ts``.

    Works on one solution; ``jax.vmap`` it (with the excitation) for an ensemble.
    """
    return jax.vmap(lambda t, y: model.observables(t, y, params, excitation))(sol.ts, sol.ys)


def summary(model: AbstractModel, sol: Solution, params: WEC, excitation: ExcitationHistory, *, t_start: float = 0.0) -> dict:
    """Scalar figures of one trajectory over t >= ``t_start`` [s].

    max_abs_X [m]; mean_cylinder_pressure, the time mean of the sealed pressure
    max(P_A, P_B) [Pa]; mean_hp_pressure, mean_lp_pressure [Pa]; mean_power, the generator's
    mean electrical power R_g omega_m^2 [W]; blocked_fraction (incompressible model only:
    the fraction of time the buoy is stuck).
    """
    obs = along(model, sol, params, excitation)
    window = sol.ts >= t_start
    weight = window / jnp.sum(window)

    def mean(a):
        return jnp.sum(a * weight)

    out = {
        "max_abs_X": jnp.max(jnp.where(window, jnp.abs(sol.ys[:, 0]), 0.0)),
        "mean_cylinder_pressure": mean(jnp.maximum(obs["P_A"], obs["P_B"])),
        "mean_hp_pressure": mean(obs["P_HP"]),
        "mean_lp_pressure": mean(obs["P_LP"]),
        "mean_power": mean(obs["generator_power"]),
    }
    if "stuck" in obs:
        out["blocked_fraction"] = mean(obs["stuck"].astype(jnp.float64))
    return out
