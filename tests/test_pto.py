"""Hydraulic components alone, against hand-worked numbers and the paper's Table 1."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from wecjax import pto
from wecjax.config import PAPER_TABLE1


def test_valve_laminar_and_turbulent_limits(params):
    valve, oil = params.valve, params.oil
    area = np.pi * 0.05**2 / 4
    w = 4e-5 * 100 / (2 * 0.7 * 0.05)  # nu R_t / (2 c_t D_v)
    # Laminar: q ~ c_t A_v dp / (rho w) for dp << rho w^2 / 2.
    dp = 1e-3 * 850 * w**2
    assert float(pto.valve_flow(dp, valve, oil)) == pytest.approx(0.7 * area * dp / (850 * w), rel=1e-3)
    # Turbulent: q -> c_t A_v sqrt(2 dp / rho) - c_t A_v w.
    dp = 2e6
    assert float(pto.valve_flow(dp, valve, oil)) == pytest.approx(0.7 * area * (np.sqrt(2 * dp / 850) - w), rel=1e-3)
    assert float(pto.valve_flow(-1e6, valve, oil)) == 0.0  # a check valve


def test_valve_inverse(params):
    q = jnp.linspace(0.0, 0.05, 11)
    dp = pto.valve_pressure_drop(q, params.valve, params.oil)
    np.testing.assert_allclose(pto.valve_flow(dp, params.valve, params.oil), q, atol=1e-15)


def test_valve_balance_solves_its_equation(params):
    """q = valve_balance(c, g) is the flow with q = valve_flow(c + g q): checked through the
    independent inverse law (valve_pressure_drop(q) = c + g q), over drops from laminar to
    turbulent and compliances from none to stiff; 0 for c <= 0 (shut); valve_flow itself at g = 0."""
    valve, oil = params.valve, params.oil
    c = jnp.array([1e-2, 1.0, 1e2, 1e4, 1e6, 3e7])[:, None]
    g = -jnp.array([0.0, 1e6, 1e9, 1e12])[None, :]
    q = pto.valve_balance(c, g, valve, oil)
    assert np.all(np.asarray(q) > 0)
    # The residual against the drop (at stiff compliances c + g q cancels down to a small drop).
    residual = pto.valve_pressure_drop(q, valve, oil) - (c + g * q)
    assert np.all(np.abs(np.asarray(residual)) <= 1e-13 * np.asarray(c))
    np.testing.assert_allclose(q[:, 0], pto.valve_flow(c[:, 0], valve, oil), rtol=1e-10)
    assert float(pto.valve_balance(-1e5, -1e9, valve, oil)) == 0.0 == float(pto.valve_balance(0.0, -1e9, valve, oil))


def test_accumulator_isentropic(params):
    acc = params.hp
    assert float(pto.accumulator_pressure(0.0, acc)) == pytest.approx(6e6)
    # Half the gas volume: P = P0 2^gamma.
    assert float(pto.accumulator_pressure(1.5, acc)) == pytest.approx(6e6 * 2**1.4)
    assert float(pto.accumulator_pressure(pto.accumulator_volume_at(18e6, acc), acc)) == pytest.approx(18e6)


def test_chamber_volumes_and_force(params):
    cyl = params.cylinder
    ap = np.pi * 0.08**2  # D = 0.16 m
    va, vb = pto.chamber_volumes(0.5, cyl)
    assert float(va) == pytest.approx(ap * 2.0)  # A_p (L - X)
    assert float(vb) == pytest.approx(0.75 * ap * 3.0)  # alpha A_p (L + X): the corrected sign
    assert float(pto.pto_force(2e6, 1e6, cyl)) == pytest.approx(ap * 2e6 - 0.75 * ap * 1e6)


def test_fluid_stiffness_is_the_chamber_spring(params):
    # Compress the oil by a piston displacement dX at fixed oil mass: dP_A = beta A_p dX / V_A,
    # dP_B = -beta alpha A_p dX / V_B; the restoring force change is K_fluid dX (eq. 23).
    cyl, beta = params.cylinder, 1.4e9
    x, dx = 0.3, 1e-7
    va, vb = pto.chamber_volumes(x, cyl)
    ap, alpha = cyl.piston_area, cyl.area_ratio
    df = pto.pto_force(beta * ap * dx / va, -beta * alpha * ap * dx / vb, cyl)
    assert float(df / dx) == pytest.approx(float(pto.fluid_stiffness(x, cyl, beta)), rel=1e-9)


def test_minimum_stiffness_position(params):
    cyl = params.cylinder
    xmin = pto.minimum_stiffness_position(cyl)
    assert abs(float(jax.grad(pto.fluid_stiffness)(xmin, cyl, 1.4e9))) < 1e-3
    a = 0.75
    # The paper's eq. 26 printed form: L (2 sqrt(a) - (1 + a)) / (1 - a).
    assert float(xmin) == pytest.approx(2.5 * (2 * np.sqrt(a) - (1 + a)) / (1 - a), rel=1e-12)


TABLE1 = PAPER_TABLE1  # the paper's Table 1 as printed


@pytest.mark.parametrize("length", sorted(TABLE1))
def test_table1_to_the_printed_digits(length):
    # Every printed digit reproduces with beta = 1.0e9 Pa (the text's 1.4e9 gives K_min 1.4x
    # larger), V = 2 pi 0.08^2 2.5 = 0.100531 m^3 (D = 0.16 m at L = 2.5 m; "0.1005" is rounded:
    # it misses D at L = 1.0 and K_min in the 4th digit), m + A_inf = 4.05e5 kg, S = 7.9e5 N/m.
    d, xmin, kmin, wmin = TABLE1[length]
    cyl = wecjax.Cylinder(half_length=length, volume=2 * np.pi * 0.08**2 * 2.5, area_ratio=0.75)
    x = pto.minimum_stiffness_position(cyl)
    k = pto.fluid_stiffness(x, cyl, 1.0e9)
    w = pto.natural_frequency(x, cyl, 1.0e9, 4.05e5, 7.9e5)
    assert round(float(cyl.diameter), 4) == d
    assert round(float(x), 4) == xmin
    assert round(float(k) / 1e7, 4) == kmin
    assert round(float(w), 2) == wmin


def test_table1_rounded_volume_misses_digits():
    # Why the unrounded volume: with V = 0.1005 the diameter at L = 1 prints as 0.2529, not 0.2530.
    cyl = wecjax.Cylinder(half_length=1.0, volume=0.1005, area_ratio=0.75)
    assert round(float(cyl.diameter), 4) == 0.2529


def test_friction_and_end_stop_are_dissipative(params):
    v = jnp.linspace(-2.0, 2.0, 41)
    f = pto.friction_force(v, params.friction)
    np.testing.assert_allclose(f, -pto.friction_force(-v, params.friction), atol=1e-9)
    assert bool(jnp.all(f * v >= 0))
    x = jnp.linspace(-2.4, 2.4, 41)
    e = pto.end_stop_force(x, 1.0, params.end_stop)
    assert bool(jnp.all(e > 0)) and float(e[-1]) > 1e3 * float(e[20])
    np.testing.assert_allclose(e, e[::-1], rtol=1e-12)
    assert float(pto.end_stop_force(2.4, 0.0, params.end_stop)) == 0.0
