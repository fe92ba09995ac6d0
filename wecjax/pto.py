"""The hydraulic power take-off, one pure function per component (SI units).

Sign conventions (SPEC section 1): X up, F_m > 0 pushes the buoy down, valve flows positive
*into* the cylinder chamber, Q_HP/Q_LP the net oil volume that has entered each accumulator.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._autodiff import scaled_by
from .params import Accumulator, CheckValve, Cylinder, EndStop, Friction, MotorGenerator, Oil

__all__ = [
    "valve_flow",
    "valve_pressure_drop",
    "valve_balance",
    "accumulator_pressure",
    "accumulator_volume_at",
    "chamber_volumes",
    "chamber_pressure_rates",
    "effective_bulk_modulus",
    "chamber_stiffness",
    "pto_force",
    "friction_force",
    "end_stop_force",
    "motor_flow",
    "motor_acceleration",
    "fluid_stiffness",
    "minimum_stiffness_position",
    "natural_frequency",
    "stiffness_table",
]

# Chamber and gas volumes are floored at this fraction of their nominal value before dividing,
# so a failing trajectory stays finite long enough for the solver to report it; simulate()
# stops with "piston reached the cylinder end" well before that floor matters.
_VOLUME_FLOOR = 1e-3
_PRESSURE_FLOOR = 1e4  # Pa: where the effective bulk modulus stops following the air's pressure
ATMOSPHERIC_PRESSURE = 101325.0  # Pa: the reference of oil.air_fraction


def _laminar_velocity(valve: CheckValve, oil: Oil):
    """w = nu R_t / (2 c_t D_v) [m/s], where the laminar and turbulent laws meet."""
    return oil.kinematic_viscosity * valve.transition_reynolds / (2.0 * valve.discharge_coefficient * valve.diameter)


def valve_flow(dp, valve: CheckValve, oil: Oil):
    """Flow through an open check valve for pressure drop ``dp`` [Pa] (0 for dp <= 0) [m^3/s].

    q = c_t A_v sqrt(2/rho max(dp, 0) + w^2) - A_v nu R_t / (2 D_v), w = nu R_t / (2 c_t D_v)
    (Borutzky et al. 2002; paper eq. 22). Since A_v nu R_t/(2 D_v) = c_t A_v w this is
    c_t A_v (sqrt(2 dp/rho + w^2) - w): laminar (q ~ dp) for small dp, turbulent (q ~ sqrt dp)
    for large. ``nu`` is the kinematic viscosity.
    """
    w = _laminar_velocity(valve, oil)
    return valve.discharge_coefficient * valve.area * (jnp.sqrt(2.0 / oil.density * jnp.maximum(dp, 0.0) + w * w) - w)


def valve_pressure_drop(q, valve: CheckValve, oil: Oil):
    """Inverse of :func:`valve_flow` for q >= 0: dp = rho/2 (u^2 + 2 u w), u = q/(c_t A_v) [Pa]."""
    w = _laminar_velocity(valve, oil)
    u = jnp.maximum(q, 0.0) / (valve.discharge_coefficient * valve.area)
    return 0.5 * oil.density * (u * u + 2.0 * u * w)


def valve_balance(drop, compliance, valve: CheckValve, oil: Oil):
    """The flow q [m^3/s] of a check valve whose pressure drop falls as its flow rises:
    q = valve_flow(drop + compliance q), with ``drop`` [Pa] the drop at no flow and
    ``compliance`` <= 0 [Pa s/m^3] the drop's change per unit flow (a valve between compliant
    volumes: the oil through it lowers the pressure upstream and raises it downstream).

    Closed form: with u = q/(c_t A_v), valve_pressure_drop(q) = drop + compliance q is the
    quadratic rho/2 u^2 + (rho w - compliance c_t A_v) u - drop = 0, whose root u >= 0 is
    2 drop / (b + sqrt(b^2 + 2 rho drop)), b = rho w - compliance c_t A_v > 0 (0 for drop <= 0:
    the valve stays shut). At compliance 0 it is :func:`valve_flow` (in a form without its
    cancellation at small drops). The fused integrator's Newton iteration lands each valve on
    this balance (``wecjax.fused``), instead of following the flow law's tangent.
    """
    w = _laminar_velocity(valve, oil)
    ca = valve.discharge_coefficient * valve.area
    rho = oil.density
    b = rho * w - compliance * ca
    c = jnp.maximum(drop, 0.0)
    return ca * 2.0 * c / (b + jnp.sqrt(b * b + 2.0 * rho * c))


def accumulator_pressure(q_in, acc: Accumulator):
    """Gas pressure P = P0 (V0 / (V0 - Q))^gamma [Pa] with Q [m^3] of oil inside."""
    gas = jnp.maximum(acc.gas_volume - q_in, _VOLUME_FLOOR * acc.gas_volume)
    return acc.precharge_pressure * jnp.exp(acc.gamma * jnp.log(acc.gas_volume / gas))


def accumulator_volume_at(pressure, acc: Accumulator):
    """Oil volume Q [m^3] at which the accumulator's gas pressure is ``pressure`` (>= P0)."""
    return acc.gas_volume * (1.0 - (acc.precharge_pressure / pressure) ** (1.0 / acc.gamma))


def chamber_volumes(x, cyl: Cylinder):
    """(V_A, V_B) = (V_A0 - A_p X, V_B0 + alpha A_p X) [m^3] (the paper's eq. 12/21 V_B sign fixed)."""
    va0, vb0 = cyl.chamber_volumes_at_rest
    ap = cyl.piston_area
    return va0 - ap * x, vb0 + cyl.area_ratio * ap * x


def effective_bulk_modulus(p, oil: Oil):
    """beta_eff(P) [Pa] of oil carrying free air, volume fraction x = ``oil.air_fraction`` at
    atmospheric pressure p0 (Merritt 1967; the review of Gholizadeh, Burton & Schoenau 2011):
    the air's volume x (p0/P)^(1/n) shrinks polytropically, the oil's (1 - x) with beta, so

        beta_eff = (x a + 1 - x) / (x a / (n P) + (1 - x) / beta),   a = (p0 / P)^(1/n),

    written as beta (1 - x + x a) / (1 - x + x a beta / (n P)), which is beta exactly for x = 0,
    where the power a is not evaluated (its derivatives in x stay exact). With 1 % air,
    beta = 1.4e9 and n = 1.4: 1.4e9 at 20 MPa, 0.19e9 at 0.5 MPa. P is floored at 10 kPa (the
    oil cavitates long before)."""
    x, n, beta = oil.air_fraction, oil.air_polytropic_index, oil.bulk_modulus
    p = jnp.maximum(p, _PRESSURE_FLOOR)
    xa = scaled_by(x, _air_expansion, p, n)
    return beta * (1.0 - x + xa) / (1.0 - x + xa * beta / (n * p))


def _air_expansion(p, n):
    """a = (p0 / P)^(1/n) of :func:`effective_bulk_modulus` [-]: the air's volume at P over its volume at p0."""
    return jnp.exp(jnp.log(ATMOSPHERIC_PRESSURE / p) / n)


def chamber_pressure_rates(x, v, q_a, q_b, p_a, p_b, cyl: Cylinder, oil: Oil):
    """dP_A/dt = beta_A/V_A (q_A + A_p V), dP_B/dt = beta_B/V_B (q_B - alpha A_p V) [Pa/s],
    beta_A, beta_B the effective bulk moduli at the chambers' pressures P_A, P_B [Pa]
    (:func:`effective_bulk_modulus`; beta itself for air-free oil).

    q_A, q_B are the net valve flows into each chamber [m^3/s].
    """
    va0, vb0 = cyl.chamber_volumes_at_rest
    va, vb = chamber_volumes(x, cyl)
    va = jnp.maximum(va, _VOLUME_FLOOR * va0)
    vb = jnp.maximum(vb, _VOLUME_FLOOR * vb0)
    ap = cyl.piston_area
    beta_a, beta_b = effective_bulk_modulus(p_a, oil), effective_bulk_modulus(p_b, oil)
    return beta_a / va * (q_a + ap * v), beta_b / vb * (q_b - cyl.area_ratio * ap * v)


def chamber_stiffness(x, p_a, p_b, cyl: Cylinder, oil: Oil):
    """The oil spring of the shut cylinder, K = A_p^2 (beta_A / V_A + alpha^2 beta_B / V_B) [N/m],
    at the chambers' effective bulk moduli: :func:`fluid_stiffness` for air-free oil."""
    va, vb = chamber_volumes(x, cyl)
    ap, a = cyl.piston_area, cyl.area_ratio
    return ap * ap * (effective_bulk_modulus(p_a, oil) / va + a * a * effective_bulk_modulus(p_b, oil) / vb)


def pto_force(p_a, p_b, cyl: Cylinder):
    """F_m = A_p P_A - alpha A_p P_B [N], positive downwards on the buoy (paper eq. 7)."""
    ap = cyl.piston_area
    return ap * p_a - cyl.area_ratio * ap * p_b


def friction_force(v, fr: Friction, *, exact_sign: bool = False):
    """Stribeck friction [N] (paper eq. 13); sign regularised by tanh unless ``exact_sign``."""
    sgn = jnp.sign(v) if exact_sign else jnp.tanh(v / fr.sign_velocity)
    return fr.viscous * v + sgn * (fr.coulomb + fr.stribeck * jnp.exp(-jnp.abs(v) / fr.stribeck_velocity))


def end_stop_force(x, v, es: EndStop):
    """Eidsmoen end stop [N] (paper eq. 14); exponents capped at 60 to stay finite."""
    up = jnp.exp(jnp.minimum(es.c_end * (x - es.x_end), 60.0))
    down = jnp.exp(jnp.minimum(-es.c_end * (x + es.x_end), 60.0))
    return es.d_end * (up + down) * v


def motor_flow(omega_m, motor: MotorGenerator):
    """q_m = D_m omega_m [m^3/s], HP -> LP."""
    return motor.displacement * omega_m


def motor_acceleration(omega_m, p_hp, p_lp, motor: MotorGenerator):
    """d(omega_m)/dt = (D_m (P_HP - P_LP) - R_g omega_m - tau_l tanh(omega_m/omega_loss)) / J [rad/s^2]."""
    torque = motor.displacement * (p_hp - p_lp) - motor.generator_damping * omega_m - motor.torque_loss * jnp.tanh(omega_m / motor.loss_speed)
    return torque / motor.inertia


def fluid_stiffness(x, cyl: Cylinder, bulk_modulus):
    """K_fluid(X) = beta A_p (1/(L - X) + alpha/(L + X)) [N/m] (paper eq. 25)."""
    L = cyl.half_length
    return bulk_modulus * cyl.piston_area * (1.0 / (L - x) + cyl.area_ratio / (L + x))


def minimum_stiffness_position(cyl: Cylinder):
    """X_min = L (sqrt(alpha) - 1)/(1 + sqrt(alpha)) [m], where dK_fluid/dX = 0.

    Equal to the paper's eq. 26, L (2 sqrt(alpha) - (1 + alpha))/(1 - alpha), for alpha != 1.
    """
    r = jnp.sqrt(cyl.area_ratio)
    return cyl.half_length * (r - 1.0) / (1.0 + r)


def natural_frequency(x, cyl: Cylinder, bulk_modulus, mass_total, hydrostatic_stiffness):
    """omega_n(X) = sqrt((K_fluid(X) + S)/(m + A_inf)) [rad/s] (paper eq. 27)."""
    return jnp.sqrt((fluid_stiffness(x, cyl, bulk_modulus) + hydrostatic_stiffness) / mass_total)


def stiffness_table(lengths, volume, area_ratio, bulk_modulus, mass_total, hydrostatic_stiffness) -> list[dict]:
    """The paper's Table 1: for each half length L [m] at fixed volume V [m^3], the bore D [m],
    X_min [m], K_min = K_fluid(X_min) [N/m] and omega_min = omega_n(X_min) [rad/s]."""
    from .params import Cylinder

    rows = []
    for length in lengths:
        cyl = Cylinder(half_length=float(length), volume=volume, area_ratio=area_ratio)
        x = minimum_stiffness_position(cyl)
        rows.append(
            {
                "L": float(length),
                "D": float(cyl.diameter),
                "X_min": float(x),
                "K_min": float(fluid_stiffness(x, cyl, bulk_modulus)),
                "omega_min": float(natural_frequency(x, cyl, bulk_modulus, mass_total, hydrostatic_stiffness)),
            }
        )
    return rows
