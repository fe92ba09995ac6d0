"""The Rosenbrock solvers of wecjax.solvers: order, error estimate, stability, and the WEC model."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from wecjax.solvers import Rodas3, Ros3p

LAM = -2.0


def _f(t, y, args):
    # y0' = -y0^2 and y1' = LAM (y1 - sin t) + cos t (a time-dependent forcing, so df/dt is
    # exercised): y0 = 1 / (1 + t), y1 = sin t + y1(0) exp(LAM t).
    return jnp.stack([-y[0] ** 2, LAM * (y[1] - jnp.sin(t)) + jnp.cos(t)])


def _exact(t, y0):
    return np.array([1.0 / (1.0 / y0[0] + t), np.sin(t) + y0[1] * np.exp(LAM * t)])


@pytest.mark.parametrize("solver", [Rodas3, Ros3p])
def test_third_order_convergence_and_second_order_error_estimate(solver):
    y0 = jnp.array([1.0, 0.5])
    T = 2.0
    errs = []
    for n in (20, 40, 80):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(_f), solver(), 0.0, T, T / n, y0, stepsize_controller=diffrax.ConstantStepSize())
        errs.append(float(np.max(np.abs(np.asarray(sol.ys[-1]) - _exact(T, np.asarray(y0))))))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 2.7) & (orders < 3.3)), orders
    # One step from the exact solution: local error O(h^4); the embedded estimate O(h^3).
    term = diffrax.ODETerm(_f)
    est = []
    for h in (0.04, 0.02, 0.01):
        _, err, *_ = solver().step(term, 0.0, h, y0, None, None, False)
        est.append(float(jnp.max(jnp.abs(err))))
    est_orders = np.log2(np.array(est[:-1]) / np.array(est[1:]))
    assert np.all((est_orders > 2.5) & (est_orders < 3.3)), est_orders


def test_stability_at_infinity():
    # y' = lam y with h lam -> -inf: Rodas3 is L-stable (R(inf) = 0); ROS3P is A-stable with
    # R(inf) = 1 - sqrt(3) (Lang & Verwer 2001).
    term = diffrax.ODETerm(lambda t, y, args: -1e9 * y)
    y0 = jnp.array([1.0])
    r_rodas = float(Rodas3().step(term, 0.0, 1.0, y0, None, None, False)[0][0])
    r_ros3p = float(Ros3p().step(term, 0.0, 1.0, y0, None, None, False)[0][0])
    assert abs(r_rodas) < 1e-6
    assert r_ros3p == pytest.approx(1 - np.sqrt(3.0), abs=1e-6)


@pytest.mark.parametrize("solver", [Rodas3, Ros3p])
def test_wec_solution_agrees_with_kvaerno3(params, solver):
    exc = wecjax.sea_excitation(jax.random.PRNGKey(2), wecjax.SeaState(4.25, 9.5), params.body, 12.0)
    ref = wecjax.simulate(params, exc, t1=12.0, save_dt=0.1, rtol=1e-9, atol=1e-9, max_steps=400_000)
    sol = wecjax.simulate(params, exc, t1=12.0, save_dt=0.1, rtol=1e-8, atol=1e-8, solver=solver(), max_steps=400_000)
    assert int(ref.result) == 0
    assert int(sol.result) == 0
    assert float(jnp.max(jnp.abs(sol.state("X") - ref.state("X")))) < 1e-5
    assert float(jnp.max(jnp.abs(sol.state("P_A") - ref.state("P_A")))) < 2e3  # Pa
    assert float(jnp.max(jnp.abs(ref.state("X")))) > 0.3  # the buoy moved
