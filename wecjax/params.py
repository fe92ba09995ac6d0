"""The machine as pytrees: one ``eqx.Module`` per physical component, SI units throughout.

Every leaf is a float or an array, so ``jax.grad`` and ``jax.vmap`` reach every physical
parameter, and ``eqx.partition``/``eqx.tree_at`` pick or change any of them. Derived
quantities (piston area, chamber volumes) are properties, never stored twice.

:func:`validate` checks a concrete parameter set and raises :class:`ParameterError` naming
the offending parameter; ``simulate`` and the command line call it before any JAX work.
The reference values and where each comes from are in :mod:`wecjax.config`.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .radiation import RadiationStateSpace

__all__ = [
    "Body",
    "Cylinder",
    "Oil",
    "CheckValve",
    "Accumulator",
    "MotorGenerator",
    "Friction",
    "EndStop",
    "WEC",
    "ParameterError",
    "validate",
]

Scalar = float | jax.Array


class Body(eqx.Module):
    """The heaving buoy (rigidly joined to the piston).

    Attributes:
        mass: m [kg].
        added_mass_inf: A_inf [kg].
        hydrostatic_stiffness: S = rho_w g pi r^2 [N/m].
        radiation: state-space radiation memory (dz/dt = A z + B V, force C z).
        excitation_omega, excitation_gain: |F_exc|/zeta [N/m] against omega [rad/s], the table
            that turns wave amplitudes into excitation force.
    """

    mass: Scalar
    added_mass_inf: Scalar
    hydrostatic_stiffness: Scalar
    radiation: RadiationStateSpace
    excitation_omega: jax.Array
    excitation_gain: jax.Array


class Cylinder(eqx.Module):
    """Double-acting cylinder; the piston is at mid-stroke (X = 0) at rest.

    Attributes:
        half_length: L, half the stroke [m]; chamber A has V_A0 = A_p L at X = 0.
        volume: V = 2 A_p L, the swept volume of the piston side [m^3].
        area_ratio: alpha = (A_p - A_rod)/A_p, annulus (chamber B) to piston area [-].
    """

    half_length: Scalar
    volume: Scalar
    area_ratio: Scalar

    @property
    def piston_area(self):
        """A_p = V / (2 L) [m^2]."""
        return self.volume / (2.0 * self.half_length)

    @property
    def diameter(self):
        """Bore D = sqrt(4 A_p / pi) [m]."""
        return (4.0 * self.piston_area / math.pi) ** 0.5

    @property
    def chamber_volumes_at_rest(self):
        """(V_A0, V_B0) = (A_p L, alpha A_p L) [m^3] (paper eq. 24)."""
        a = self.piston_area * self.half_length
        return a, self.area_ratio * a


class Oil(eqx.Module):
    """Hydraulic oil.

    Attributes:
        density: rho [kg/m^3].
        kinematic_viscosity: nu [m^2/s].
        bulk_modulus: beta of the air-free oil [Pa].
        air_fraction: volume fraction of free (entrained) air at atmospheric pressure [-]; 0
            for air-free oil, whose bulk modulus is then beta at every pressure
            (:func:`wecjax.pto.effective_bulk_modulus`).
        air_polytropic_index: n of the air's compression, p V^n constant [-] (1 isothermal,
            1.4 adiabatic).
    """

    density: Scalar
    kinematic_viscosity: Scalar
    bulk_modulus: Scalar
    air_fraction: Scalar = 0.0
    air_polytropic_index: Scalar = 1.4


class CheckValve(eqx.Module):
    """One check valve (all four are alike), Borutzky et al. (2002) orifice law.

    Attributes:
        diameter: D_v [m] (flow area A_v = pi D_v^2 / 4).
        discharge_coefficient: c_t, turbulent discharge coefficient [-].
        transition_reynolds: R_t, Reynolds number where the laminar and turbulent laws meet [-].
    """

    diameter: Scalar
    discharge_coefficient: Scalar
    transition_reynolds: Scalar

    @property
    def area(self):
        return math.pi * self.diameter**2 / 4.0


class Accumulator(eqx.Module):
    """Gas-charged accumulator, isentropic: P (V0 - Q)^gamma = P0 V0^gamma.

    Attributes:
        precharge_pressure: P0 [Pa], gas pressure with no oil inside (Q = 0).
        gas_volume: V0 [m^3], gas volume at pre-charge.
        gamma: ratio of specific heats [-].
        initial_pressure: gas pressure at t = 0 [Pa] (>= P0); sets the initial oil volume Q(0).
    """

    precharge_pressure: Scalar
    gas_volume: Scalar
    gamma: Scalar
    initial_pressure: Scalar


class MotorGenerator(eqx.Module):
    """Hydraulic motor (HP -> LP) on one shaft with a resistive generator.

    J d(omega_m)/dt = D_m (P_HP - P_LP) - R_g omega_m - tau_loss tanh(omega_m / omega_loss).

    Attributes:
        displacement: D_m [m^3/rad]; motor flow q_m = D_m omega_m.
        inertia: J [kg m^2].
        generator_damping: R_g [N m s/rad]; electrical power R_g omega_m^2.
        torque_loss: tau_l [N m], the equivalent loss torque (friction, leakage).
        loss_speed: omega_loss [rad/s], regularisation of the loss torque's sign.
    """

    displacement: Scalar
    inertia: Scalar
    generator_damping: Scalar
    torque_loss: Scalar
    loss_speed: Scalar


class Friction(eqx.Module):
    """Stribeck seal friction F_f = sigma V + sgn(V)(F_c0 + F_s0 exp(-|V|/c_s)).

    sgn is tanh(V / sign_velocity): the ideal sign makes the ODE's right-hand side
    discontinuous at every reversal. The incompressible model, whose stick phases are handled
    by a switch, uses the exact sign.

    Attributes: viscous sigma [N s/m], coulomb F_c0 [N], stribeck F_s0 [N],
    stribeck_velocity c_s [m/s], sign_velocity [m/s].
    """

    viscous: Scalar
    coulomb: Scalar
    stribeck: Scalar
    stribeck_velocity: Scalar
    sign_velocity: Scalar


class EndStop(eqx.Module):
    """Eidsmoen (1995) end stop, F_end = D_end (e^{C_end (X - X_end)} + e^{-C_end (X + X_end)}) V.

    Attributes: x_end [m] (< L: where the force starts to dominate), c_end [1/m], d_end [N s/m].
    """

    x_end: Scalar
    c_end: Scalar
    d_end: Scalar


class WEC(eqx.Module):
    """The whole converter: buoy, cylinder, oil, valves, accumulators, motor, seals, end stop."""

    body: Body
    cylinder: Cylinder
    oil: Oil
    valve: CheckValve
    hp: Accumulator
    lp: Accumulator
    motor: MotorGenerator
    friction: Friction
    end_stop: EndStop
    gravity: Scalar = 9.81


class ParameterError(ValueError):
    """A physical parameter is outside the range where the model means anything."""


def traced_floats(tree):
    """A parameter pytree with its Python-float leaves as float64 arrays, for a jit boundary.
    ``eqx.filter_jit`` keeps Python floats static (baked into the compiled program), so without
    this every new cylinder, machine or sea state would compile the whole solve again (6-16 s
    here), in-process and in the persistent compilation cache alike; with it, one compile per
    shape serves every value (``tests/test_wear.py`` counts the compiles)."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64) if isinstance(x, float) else x, tree)


def _concrete(x):
    return not isinstance(x, jax.core.Tracer)


def _value(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


def validate(params: WEC) -> WEC:
    """Raise :class:`ParameterError` naming the first invalid parameter; return ``params``.

    Skips silently when leaves are traced (inside ``jit``/``grad``): checks need values.
    """
    leaves = jax.tree_util.tree_leaves(params)
    if not all(_concrete(x) for x in leaves):
        return params
    for path, leaf in jax.tree_util.tree_leaves_with_path(params):
        if not np.all(np.isfinite(_value(leaf))):
            raise ParameterError(f"{jax.tree_util.keystr(path).lstrip('.')} is not finite: {leaf!r}")

    def positive(name, value):
        if not np.all(_value(value) > 0):
            raise ParameterError(f"{name} must be positive, got {float(np.min(_value(value)))!r}")

    def non_negative(name, value):
        if not np.all(_value(value) >= 0):
            raise ParameterError(f"{name} must be >= 0, got {float(np.min(_value(value)))!r}")

    b, c, es = params.body, params.cylinder, params.end_stop
    positive("body.mass", b.mass)
    non_negative("body.added_mass_inf", b.added_mass_inf)
    non_negative("body.hydrostatic_stiffness", b.hydrostatic_stiffness)
    if np.max(np.linalg.eigvals(_value(b.radiation.A)).real) >= 0:
        raise ParameterError("body.radiation.A is not stable (an eigenvalue has real part >= 0)")
    positive("cylinder.half_length", c.half_length)
    positive("cylinder.volume", c.volume)
    a = float(_value(c.area_ratio))
    if not 0 < a <= 1:
        raise ParameterError(f"cylinder.area_ratio must be in (0, 1], got {a!r}")
    positive("oil.density", params.oil.density)
    positive("oil.kinematic_viscosity", params.oil.kinematic_viscosity)
    positive("oil.bulk_modulus", params.oil.bulk_modulus)
    positive("oil.air_polytropic_index", params.oil.air_polytropic_index)
    x = float(_value(params.oil.air_fraction))
    if not 0 <= x < 1:
        raise ParameterError(f"oil.air_fraction must be in [0, 1), got {x!r}")
    positive("valve.diameter", params.valve.diameter)
    positive("valve.discharge_coefficient", params.valve.discharge_coefficient)
    positive("valve.transition_reynolds", params.valve.transition_reynolds)
    for side in ("hp", "lp"):
        acc = getattr(params, side)
        positive(f"{side}.precharge_pressure", acc.precharge_pressure)
        positive(f"{side}.gas_volume", acc.gas_volume)
        if not float(_value(acc.gamma)) >= 1.0:
            raise ParameterError(f"{side}.gamma must be >= 1, got {float(_value(acc.gamma))!r}")
        if float(_value(acc.initial_pressure)) < float(_value(acc.precharge_pressure)):
            raise ParameterError(
                f"{side}.precharge_pressure ({float(_value(acc.precharge_pressure)):.4g} Pa) is above its "
                f"initial operating pressure {side}.initial_pressure ({float(_value(acc.initial_pressure)):.4g} Pa): "
                "a gas accumulator cannot hold oil below its pre-charge"
            )
    if float(_value(params.lp.initial_pressure)) >= float(_value(params.hp.initial_pressure)):
        raise ParameterError("lp.initial_pressure must be below hp.initial_pressure")
    m = params.motor
    positive("motor.displacement", m.displacement)
    positive("motor.inertia", m.inertia)
    non_negative("motor.generator_damping", m.generator_damping)
    non_negative("motor.torque_loss", m.torque_loss)
    positive("motor.loss_speed", m.loss_speed)
    f = params.friction
    for name in ("viscous", "coulomb", "stribeck"):
        non_negative(f"friction.{name}", getattr(f, name))
    positive("friction.stribeck_velocity", f.stribeck_velocity)
    positive("friction.sign_velocity", f.sign_velocity)
    positive("end_stop.x_end", es.x_end)
    positive("end_stop.c_end", es.c_end)
    non_negative("end_stop.d_end", es.d_end)
    if float(_value(es.x_end)) >= float(_value(c.half_length)):
        raise ParameterError(
            f"end_stop.x_end ({float(_value(es.x_end))} m) must be less than cylinder.half_length "
            f"({float(_value(c.half_length))} m): the end stop has to act inside the cylinder"
        )
    positive("gravity", params.gravity)
    return params
