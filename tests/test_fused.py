"""The fused ensemble integrator of wecjax.fused: linear algebra, accuracy against closed
forms, lane independence, status codes, and the WEC statistics against the diffrax path."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from wecjax import fused
from wecjax.fused import (
    BalancedValves,
    Batching,
    CutValves,
    Forward,
    FusedSolver,
    LowRank,
    MatrixReuse,
    Newton,
    Reverse,
    StepController,
    Structure,
    TangentValves,
)
from wecjax import montecarlo as mc
from wecjax.model import LinearBlock
from wecjax import SimulationResult

LAM = -50.0  # a stiff-ish decay, so the implicit stages matter
# Kvaerno3 stepping and writing one attempt at a time: the solver most of these tests were written for.
K3 = FusedSolver(method="kvaerno3", batching=Batching(max_lanes=None, steps_per_write=0))


def _f(t, y, lam):
    # y0' = -y0^2 and y1' = lam (y1 - sin t) + cos t: y0 = 1/(1/y0(0) + t), y1 = sin t + y1(0) e^(lam t).
    return jnp.stack([-(y[0] ** 2), lam * (y[1] - jnp.sin(t)) + jnp.cos(t)])


def _exact(t, y0, lam):
    t = np.asarray(t)
    return np.stack([1.0 / (1.0 / y0[0] + t), np.sin(t) + y0[1] * np.exp(lam * t)], axis=-1)


def test_inverse_matches_numpy():
    rng = np.random.default_rng(0)
    n, b = 13, 5
    w = rng.normal(size=(b, n, n)) + 20.0 * np.eye(n)
    inv = np.asarray(fused.inverse(jnp.asarray(np.transpose(w, (1, 2, 0)))))
    np.testing.assert_allclose(np.transpose(inv, (2, 0, 1)), np.linalg.inv(w), rtol=1e-12, atol=1e-14)
    x = rng.normal(size=(n, b))
    np.testing.assert_allclose(np.asarray(fused.matvec(jnp.asarray(inv), jnp.asarray(x))), np.einsum("bij,jb->ib", np.linalg.inv(w), x), rtol=1e-12)


def test_low_rank_products_over_the_support_equal_the_dense_ones():
    # The valve correction's products with a and b (n, m, B), summed over each column's support
    # only, against the dense contractions, on factors that are zero outside the support.
    rng = np.random.default_rng(1)
    n, m, b = 13, 4, 5
    support = ((8, 11), (8, 12), (9, 11), (9, 12))
    mask = np.zeros((n, m, 1))
    for k, rows in enumerate(support):
        mask[list(rows), k] = 1.0
    fa, fb = (jnp.asarray(rng.normal(size=(n, m, b)) * mask) for _ in range(2))
    m_inv = jnp.asarray(rng.normal(size=(b, n, n)))
    x, v = jnp.asarray(rng.normal(size=(n, b))), jnp.asarray(rng.normal(size=(n, m, b)))
    np.testing.assert_allclose(
        np.asarray(fused.linalg.inverse_times_low_rank(m_inv, fa, support)), np.einsum("bij,jkb->ikb", m_inv, fa), rtol=1e-13, atol=1e-14
    )
    np.testing.assert_allclose(np.asarray(fused.linalg.low_rank_dot(fb, x, support)), np.einsum("jkb,jb->kb", fb, x), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(np.asarray(fused.linalg.low_rank_dot(fb, v, support)), np.einsum("jkb,jkb->kb", fb, v), rtol=1e-13, atol=1e-14)
    for bad in (((8, 11),), ((8, 13), (8, 12), (9, 11), (9, 12)), ((8, 8), (8, 12), (9, 11), (9, 12))):
        with pytest.raises(ValueError, match="low_rank_support"):
            fused.linalg.inverse_times_low_rank(m_inv, fa, fused.linalg.check_support(bad, n))


@pytest.mark.parametrize("method", ["kvaerno3", "kvaerno4", "rodas3"])
def test_samples_match_closed_form_and_tolerance_orders_error(method):
    y0 = np.array([[1.0, 0.5], [2.0, -0.3], [0.5, 0.0]])
    lam = jnp.array([LAM, -5.0, -0.5])
    errs = []
    for tol in (1e-5, 1e-8):
        sol = fused.integrate_batch(
            _f, lam, jnp.asarray(y0), 0.0, 0.05, 40, FusedSolver(method=method, batching=Batching(steps_per_write=0)), rtol=tol, atol=tol
        )
        assert np.all(np.asarray(sol.status) == SimulationResult.SUCCESSFUL)
        ts = 0.05 * np.arange(41)
        err = max(np.max(np.abs(np.asarray(sol.ys[i]) - _exact(ts, y0[i], float(lam[i])))) for i in range(3))
        errs.append(err)
    # Every sample (dense output included) is within a small multiple of the tolerance, and
    # tightening the tolerance by 1e3 reduces the error by at least 1e2.
    assert errs[0] < 2e-4 and errs[1] < 1e-6, errs
    assert errs[1] < errs[0] / 100, errs


def _oscillator(t, u, args):
    return jnp.stack([u[1], -u[0]])


def test_state_tolerance_factors_tighten_that_state_alone():
    """x' = v, v' = -x from (1, 0): x = cos t. With state_tolerance_factors ((0, 0.01),) the
    position's tolerance is 100x tighter: its error against the closed form falls by more than
    10x (Kvaerno4's local error ~ tol, so ~100x expected), for more steps; a factor of 1 is the
    same solve bit for bit; bad factors and a state past the last are refused."""
    ts = 0.1 * np.arange(101)
    sols = {}
    for factors in ((), ((0, 0.01),), ((1, 1.0),)):
        sol = fused.integrate_batch(
            _oscillator,
            jnp.zeros((1,)),
            jnp.array([[1.0, 0.0]]),
            0.0,
            0.1,
            100,
            FusedSolver(method="kvaerno4", controller=StepController(state_tolerance_factors=factors), batching=Batching(steps_per_write=0)),
            rtol=1e-5,
            atol=1e-5,
        )
        assert int(sol.status[0]) == SimulationResult.SUCCESSFUL
        sols[factors] = sol
    err = {k: float(np.max(np.abs(np.asarray(sol.ys[0, :, 0]) - np.cos(ts)))) for k, sol in sols.items()}
    assert err[(0, 0.01),] < 0.1 * err[()], err
    assert int(sols[(0, 0.01),].num_steps[0]) > int(sols[()].num_steps[0])
    np.testing.assert_array_equal(np.asarray(sols[(1, 1.0),].ys), np.asarray(sols[()].ys))
    for bad in (((0, 0.0),), ((0, 0.1), (0, 0.2)), ((-1, 0.1),), ((0.5, 0.1),), [(0, 0.1)]):
        with pytest.raises(ValueError, match="state_tolerance_factors"):
            StepController(state_tolerance_factors=bad)
    with pytest.raises(ValueError, match="state_tolerance_factors names state 2"):
        fused.integrate_batch(
            _oscillator,
            jnp.zeros((1,)),
            jnp.array([[1.0, 0.0]]),
            0.0,
            0.1,
            10,
            dataclasses.replace(K3, controller=StepController(state_tolerance_factors=((2, 0.1),))),
            rtol=1e-5,
            atol=1e-5,
        )


def test_traced_steps_lie_on_the_closed_form():
    # trace_steps keeps each accepted step's end: increasing times ending at t_end, one per
    # accepted step, and states on the exact solution to the tolerance's order.
    y0 = np.array([[1.0, 0.5], [2.0, -0.3]])
    lam = jnp.array([LAM, -0.5])
    sol = fused.integrate_batch(_f, lam, jnp.asarray(y0), 0.0, 0.05, 40, K3, rtol=1e-7, atol=1e-7, trace_steps=500)
    for i in range(2):
        n = int(sol.num_steps[i] - sol.num_rejected[i])
        t, u = np.asarray(sol.step_t[i]), np.asarray(sol.step_u[i])
        assert 5 < n < 500 and np.all(np.isnan(t[n:])) and np.all(np.diff(t[:n]) > 0) and t[n - 1] == pytest.approx(2.0)
        np.testing.assert_allclose(u[:n], _exact(t[:n], y0[i], float(lam[i])), atol=1e-5)


def test_forward_mode_sensitivities_match_closed_form():
    # d/d lam of y1 = sin t + y1(0) e^(lam t) is y1(0) t e^(lam t); d/d y0(0) of
    # y0 = 1/(1/y0(0) + t) is 1/(1 + y0(0) t)^2. One jvp, tangents in lam and in the first state.
    y0 = np.array([[1.0, 0.5], [2.0, -0.3], [0.5, 0.8]])
    lam = np.array([LAM, -5.0, -0.5])
    ts = 0.05 * np.arange(41)
    want_lam = y0[:, 1:2] * ts * np.exp(lam[:, None] * ts)
    want_y0 = 1.0 / (1.0 + y0[:, :1] * ts) ** 2
    tangent_u = np.zeros_like(y0)
    tangent_u[:, 0] = 1.0
    errs = []
    for tol in (1e-5, 1e-8):
        solve = lambda lm, u: fused.integrate_batch(_f, lm, u, 0.0, 0.05, 40, K3, rtol=tol, atol=tol).ys  # noqa: E731
        _, dys = jax.jvp(solve, (jnp.asarray(lam), jnp.asarray(y0)), (jnp.ones(3), jnp.asarray(tangent_u)))
        dys = np.asarray(dys)
        errs.append(max(np.max(np.abs(dys[:, :, 1] - want_lam)), np.max(np.abs(dys[:, :, 0] - want_y0))))
    assert errs[0] < 2e-4 and errs[1] < 1e-6, errs
    assert errs[1] < errs[0] / 100, errs


def test_lanes_are_independent():
    y0 = jnp.array([[1.0, 0.5], [2.0, -0.3], [0.5, 0.0], [1.5, 0.2]])
    lam = jnp.array([LAM, -5.0, -0.5, -500.0])
    solver = K3
    together = fused.integrate_batch(_f, lam, y0, 0.0, 0.1, 20, solver, rtol=1e-6, atol=1e-6)
    for i in range(4):
        alone = fused.integrate_batch(_f, lam[i : i + 1], y0[i : i + 1], 0.0, 0.1, 20, solver, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(np.asarray(alone.ys[0]), np.asarray(together.ys[i]), rtol=1e-10, atol=1e-12)
        assert int(alone.num_steps[0]) == int(together.num_steps[i])


def test_event_and_step_budget_status():
    y0 = jnp.array([[1.0, 0.5], [1.0, 0.5]])
    lam = jnp.array([-1.0, -1.0])

    def below(y, lam):  # y0 = 1/(1 + t) falls below 0.6 at t = 2/3
        return y[0] < 0.6

    sol = fused.integrate_batch(_f, lam, y0, 0.0, 0.1, 20, K3, rtol=1e-6, atol=1e-6, event=below)
    assert np.all(np.asarray(sol.status) == SimulationResult.EVENT)
    # Samples up to the event are written; later ones are NaN.
    assert np.all(np.asarray(sol.ys[0, :6, 0]) > 0.6) and np.all(np.isnan(np.asarray(sol.ys[0, 10:])))
    starved = fused.integrate_batch(_f, lam, y0, 0.0, 0.1, 20, K3, rtol=1e-6, atol=1e-6, max_steps=3)
    assert np.all(np.asarray(starved.status) == SimulationResult.SOLVER_FAILED)


K_VALVE = 1e6  # the slope of a stiff one-sided law, like an open check valve's (1/tau ~ 1e6 /s)


def _valve(t, y, k):
    # y' = 1 - K max(y, 0) from y = -1: y = t - 1 until t = 1, then y = (1 - exp(-K (t - 1))) / K.
    return 1.0 - k * jnp.maximum(y, 0.0)


def _valve_low_rank(y, k):
    # d rhs / dy = a diag(kappa) b^T with kappa = K [y > 0], a = -1, b = 1 (and nothing else).
    return jnp.where(y[:1] > 0, k, 0.0), -jnp.ones((1, 1)), jnp.ones((1, 1))


def test_low_rank_newton_steps_across_a_one_sided_stiff_law():
    """A law that becomes stiff as it switches on, like a check valve opening, integrated with
    and without the low-rank correction of the Newton matrix (the slope at the iterate instead
    of the step start's 0): both must match the closed form to the tolerance."""
    k = jnp.array([K_VALVE])
    y0 = jnp.array([[-1.0]])
    for low_rank in (None, _valve_low_rank):
        sol = fused.integrate_batch(
            _valve, k, y0, 0.0, 0.05, 40, K3, rtol=1e-8, atol=1e-8, structure=Structure(None if low_rank is None else LowRank(low_rank))
        )
        assert int(sol.status[0]) == SimulationResult.SUCCESSFUL
        t = np.arange(41) * 0.05
        exact = np.where(t <= 1.0, t - 1.0, (1.0 - np.exp(-K_VALVE * np.clip(t - 1.0, 0.0, None))) / K_VALVE)
        np.testing.assert_allclose(np.asarray(sol.ys[0, :, 0]), exact, atol=1e-7)


W_TURB = 1e-3  # where a valve-like law turns from laminar (linear) to turbulent (square root)


def _turbulent(t, y, k):
    # y' = 1 - K q(y), q = sqrt(max(y, 0) + w^2) - w: q = 0 for y <= 0 (shut), then laminar
    # (slope K / 2w) near 0 and concave beyond, as a check valve's flow in its pressure drop.
    return 1.0 - k * (jnp.sqrt(jnp.maximum(y, 0.0) + W_TURB**2) - W_TURB)


def _turbulent_slope(y, k):
    return jnp.where(y > 0, k / (2 * jnp.sqrt(jnp.maximum(y, 0.0) + W_TURB**2)), 0.0)


def _turbulent_low_rank(y, k):
    return _turbulent_slope(y[:1], k), -jnp.ones((1, 1)), jnp.ones((1, 1))


def _turbulent_exact(t, k):
    # y = t - 1 until t = 1; then with s = sqrt(y + w^2) and A = 1 + K w, dt = 2 s ds / (A - K s):
    # t - 1 = F(s) - F(w), F(s) = -(2/K) (s + (A/K) log(A - K s)), solved for s by bisection.
    import scipy.optimize

    a = 1.0 + k * W_TURB
    big_f = lambda s: -(2 / k) * (s + (a / k) * np.log(a - k * s))  # noqa: E731
    out = []
    for ti in np.asarray(t):
        g = lambda s: big_f(s) - big_f(W_TURB) - (ti - 1.0)  # noqa: E731
        if ti <= 1.0:
            out.append(ti - 1.0)
        elif g(a / k * (1 - 1e-15)) < 0:  # at the equilibrium s = A / K to rounding
            out.append((a / k) ** 2 - W_TURB**2)
        else:
            s = scipy.optimize.brentq(g, W_TURB, a / k * (1 - 1e-15), xtol=1e-16, rtol=1e-15)
            out.append(s * s - W_TURB**2)
    return np.array(out)


def test_newton_step_cut_at_a_kink_stops_the_iteration_cycling():
    """One implicit stage z - base - hg (1 - K q(z)) = 0 with a valve-like law q from a shut
    predictor, by fused.newton_iterate with the slope at each iterate: without the switch, simplified
    Newton cycles (the shut side's step lands far on the open side, where the concave law's
    tangent throws it back shut), even in 10 iterations; with the switch z its step is cut at the
    kink and it converges, in at most 5 iterations, to the root found by bisection."""
    import scipy.optimize

    k, hg, base = 1e4, 0.01, 0.5
    root = scipy.optimize.brentq(lambda z: z - base - hg * float(_turbulent(0.0, jnp.array(z), k)), -1.0, 1.0, xtol=1e-15)
    assert 0 < root < 1e-3  # the valve opens, just

    def solve(iterations, switched):
        slopes = (lambda z, _: (_turbulent_slope(z, k), z)) if switched else (lambda z, _: (_turbulent_slope(z, k), None))
        # Shut at the step's start: M = 1, and the law's part a diag(kappa) b^T has a = -1, b = 1.
        correction = (jnp.zeros((1, 1)), -jnp.ones((1, 1, 1)), jnp.ones((1, 1, 1)), -jnp.ones((1, 1)))
        return fused.newton.newton_iterate(
            lambda t, z, _: _turbulent(t, z, k),
            slopes,
            None,
            dataclasses.replace(K3, newton=Newton(iterations=iterations, valves=CutValves(check_samples=False))),
            None,
            jnp.full((1, 1), -0.1),
            jnp.full((1, 1), base),
            0.0,
            jnp.full((1,), hg),
            jnp.full((1, 1), 1e-6),
            jnp.ones((1, 1, 1)),
            correction,
            None,
            (),
            (),
            (),
            jnp.ones((1,), bool),
        )

    for iterations in (3, 10):
        z, good = solve(iterations, False)
        assert not bool(good[0]) and abs(float(z[0, 0]) - root) > 0.1
    z, good = solve(5, True)
    assert bool(good[0])
    np.testing.assert_allclose(float(z[0, 0]), root, rtol=1e-6)


def _turbulent_balance(c, g, k):
    # The flow Q = K q of _turbulent's law at its balance Q = K q(c + g Q), g <= 0: with
    # q = sqrt(y + w^2) - w, (Q/K)^2 + (2w/K - g) Q - c = 0.
    b = 2 * W_TURB / k - g
    c = jnp.maximum(c, 0.0)
    return 2 * c / (b + jnp.sqrt(b * b + 4 * c / k**2))


@pytest.mark.parametrize("predictor", [-0.1, 0.0, 2e-3, 0.05])
def test_newton_at_the_laws_balance_converges_where_the_tangent_cycles(predictor):
    """The stage of test_newton_step_cut_at_a_kink_stops_the_iteration_cycling (a valve-like law,
    shut at the step's start), by fused.newton_iterate with the law at its balance
    (_balanced_update): the stage equation is linear but for the law, so the first iteration
    lands on the root (found by bisection) from any predictor, shut, at the kink, open a little
    or far, and the iteration converges at the second, the earliest the test allows. From the
    same predictors the tangent with the cut needs 5 or 6 (from the one at the kink, it had not
    converged in 8 when written)."""
    import scipy.optimize

    k, hg, base = 1e4, 0.01, 0.5
    root = scipy.optimize.brentq(lambda z: z - base - hg * float(_turbulent(0.0, jnp.array(z), k)), -1.0, 1.0, xtol=1e-15)
    slopes = lambda z, _: (_turbulent_slope(z, k), z)  # noqa: E731
    correction = (jnp.zeros((1, 1)), -jnp.ones((1, 1, 1)), jnp.ones((1, 1, 1)), -jnp.ones((1, 1)))

    def solve(iterations, balanced):
        balance = (lambda c, g, _: _turbulent_balance(c, g, k)) if balanced else None
        return fused.newton.newton_iterate(
            lambda t, z, _: _turbulent(t, z, k),
            slopes,
            balance,
            dataclasses.replace(K3, newton=Newton(iterations=iterations, valves=CutValves(check_samples=False))),
            None,
            jnp.full((1, 1), predictor),
            jnp.full((1, 1), base),
            0.0,
            jnp.full((1,), hg),
            jnp.full((1, 1), 1e-9),
            jnp.ones((1, 1, 1)),
            correction,
            None,
            (),
            (),
            (),
            jnp.ones((1,), bool),
        )

    z, good = solve(2, True)
    assert bool(good[0])
    np.testing.assert_allclose(float(z[0, 0]), root, rtol=1e-12)
    z, good = solve(4, False)
    assert not bool(good[0])


@pytest.mark.parametrize("method, delta", [("kvaerno4", 1e-5), ("kvaerno3", 1e-5), ("rodas3", 1e-3)])
def test_filtered_error_estimate_steps_over_a_stiff_transient(method, delta):
    """Prothero-Robinson, y1' = lam (y1 - sin t) + cos t with lam = -1e6 from y1(0) = delta:
    the exact y1 = sin t + delta e^(lam t) has a transient of 1 us, a few times the tolerance
    (1e-6) in size. An L-stable step much longer than it lands on sin t, but the embedded
    estimate of Kvaerno's pairs is not L-stable (its stability function tends to -0.96 / -0.55
    for Kvaerno3 / 4), so it reports about delta as the error until h resolves the transient.
    Filtered by (I - h gamma J)^-1 (StepController.filter_error) the stiff part vanishes: fewer
    steps, no rejections, and every sample still on the closed form. (Rodas3's estimate
    passes a transient of 1e-5 unfiltered; at 1e-3 it too rejects steps without the filter.)"""
    y0 = np.array([[1.0, delta]])
    lam = jnp.array([-1e6])
    ts = 0.05 * np.arange(41)
    sols = {}
    for filtered in (False, True):
        sol = fused.integrate_batch(
            _f,
            lam,
            jnp.asarray(y0),
            0.0,
            0.05,
            40,
            FusedSolver(method=method, controller=StepController(filter_error=filtered), batching=Batching(steps_per_write=0)),
            rtol=1e-6,
            atol=1e-6,
        )
        assert int(sol.status[0]) == SimulationResult.SUCCESSFUL
        # Rodas3's samples are off by up to 4e-3 on this problem, with or without the filter: it
        # takes steps of up to 0.34 s, and its step ends are within 2.5e-5 (measured with
        # trace_steps); the Kvaerno methods' samples are within a few tolerances.
        tol = 1e-2 if method == "rodas3" else 1e-5
        np.testing.assert_allclose(np.asarray(sol.ys[0, 1:]), _exact(ts[1:], y0[0], -1e6), atol=tol)
        sols[filtered] = sol
    assert int(sols[True].num_rejected[0]) == 0 < int(sols[False].num_rejected[0])
    assert int(sols[True].num_steps[0]) < 0.9 * int(sols[False].num_steps[0])


def test_step_cut_at_a_kink_takes_fewer_steps_for_the_same_solution():
    """y' = 1 - K q(y) from y = -1 (the law switches on at t = 1, then y relaxes to its
    equilibrium within microseconds) integrated with the valve-aware iteration, with and without
    the switch: both match the closed form at every sample but the one at the switching instant,
    which is interpolated across the kink (there the step with the cut, longer, is off by
    2.4e-5 at this tolerance), and the cut takes fewer steps and rejects fewer. With
    check_samples_at_switches the sample at the switch is closer (6.6e-6 when written: the check
    is at the interior stage's time, not at the kink's)."""
    k = 1e4
    t = np.arange(41) * 0.05
    exact = _turbulent_exact(t, k)
    away = t != 1.0
    sols = {}
    for switched, checked in ((False, False), (True, False), (True, True)):
        switches = (lambda y, kk: (_turbulent_slope(y[:1], kk), y[:1])) if switched else None
        sol = fused.integrate_batch(
            _turbulent,
            jnp.array([k]),
            jnp.array([[-1.0]]),
            0.0,
            0.05,
            40,
            dataclasses.replace(K3, newton=Newton(valves=CutValves(check_samples=checked))),
            rtol=1e-6,
            atol=1e-6,
            structure=Structure(LowRank(_turbulent_low_rank, switches)),
        )
        assert int(sol.status[0]) == SimulationResult.SUCCESSFUL
        np.testing.assert_allclose(np.asarray(sol.ys[0, away, 0]), exact[away], rtol=1e-6, atol=1e-12)
        sols[switched, checked] = sol
    assert int(sols[True, False].num_steps[0]) < int(sols[False, False].num_steps[0])
    assert int(sols[True, False].num_rejected[0]) < int(sols[False, False].num_rejected[0])
    at_kink = {key: abs(float(sol.ys[0, 20, 0]) - exact[20]) for key, sol in sols.items()}
    assert at_kink[True, True] < 0.5 * at_kink[True, False]


@pytest.mark.slow
def test_balance_at_a_kink_needs_the_samples_check_and_gives_the_solution_in_both_modes():
    """The problem of test_step_cut_at_a_kink_takes_fewer_steps_for_the_same_solution with the
    laws at their balance (BalancedValves) instead of the cut. Without the samples
    check its steps cross the switch in one go (10 steps, none rejected, when written) and the
    samples interpolated across the kink are off by 1e-2; with the check they are on the closed
    form again, as with the cut. The reverse-mode gradient in K equals forward mode's to rounding
    (the reverse pass replays the same balanced iterations)."""
    k = 1e4
    t = np.arange(41) * 0.05
    exact = _turbulent_exact(t, k)
    away = t != 1.0
    switches = lambda y, kk: (_turbulent_slope(y[:1], kk), y[:1])  # noqa: E731
    balance = _turbulent_balance

    def solve(kk, checked=True, differentiation=Forward()):
        solver = dataclasses.replace(K3, newton=Newton(valves=BalancedValves(check_samples=checked)), differentiation=differentiation)
        return fused.integrate_batch(
            _turbulent,
            kk,
            jnp.array([[-1.0]]),
            0.0,
            0.05,
            40,
            solver,
            rtol=1e-6,
            atol=1e-6,
            structure=Structure(LowRank(_turbulent_low_rank, switches, balance)),
        )

    unchecked, checked = solve(jnp.array([k]), False), solve(jnp.array([k]))
    for sol in (unchecked, checked):
        assert int(sol.status[0]) == SimulationResult.SUCCESSFUL
    assert np.max(np.abs(np.asarray(unchecked.ys[0, away, 0]) - exact[away])) > 1e-3
    np.testing.assert_allclose(np.asarray(checked.ys[0, away, 0]), exact[away], rtol=1e-6, atol=1e-12)
    assert abs(float(checked.ys[0, 20, 0]) - exact[20]) < 1e-5

    w = jnp.asarray(np.cos(3 * t))
    objective = lambda kk, mode: jnp.sum(solve(kk, differentiation=mode).ys[0, :, 0] * w)  # noqa: E731
    forward = jax.jacfwd(lambda kk: objective(kk, Forward()))(jnp.array([k]))
    reverse = jax.grad(lambda kk: objective(kk, Reverse()))(jnp.array([k]))
    assert float(forward[0]) != 0.0
    np.testing.assert_allclose(np.asarray(reverse), np.asarray(forward), rtol=1e-10)


def test_a_kept_iteration_matrix_gives_the_solution_and_refuses_derivatives(monkeypatch):
    """FusedSolver.matrix_reuse: the iteration matrix is formed afresh (counted by a
    callback in the inverse) in fewer step attempts than there are, and the samples are still
    on the closed forms: the Prothero-Robinson problem of _f on three lanes of stiffness 1e2 to
    1e6 with the filtered estimate (as in the loose settings), and the valve-like law of
    test_balance_at_a_kink_needs_the_samples_check_and_gives_the_solution_in_both_modes with the
    balance and the samples check. A derivative through such a solve is refused, as are
    settings it cannot honour."""
    inverses = []
    plain_inverse = fused.inverse

    def counted(w):
        jax.debug.callback(lambda: inverses.append(1))
        return plain_inverse(w)

    monkeypatch.setattr(fused.stages, "inverse", counted)
    reuse = dict(matrix_reuse=MatrixReuse(factor=1.5, steps=32))
    y0 = jnp.array([[1.0, 0.3]] * 3)
    lam = jnp.array([-1e2, -1e4, -1e6])
    ts = 0.05 * np.arange(41)
    for kept in (False, True):
        inverses.clear()
        sol = fused.integrate_batch(
            _f, lam, y0, 0.0, 0.05, 40, dataclasses.replace(K3, controller=StepController(filter_error=True), **(reuse if kept else {})), rtol=1e-6, atol=1e-6
        )
        jax.block_until_ready(sol.ys)
        assert np.all(np.asarray(sol.status) == SimulationResult.SUCCESSFUL)
        attempts = int(jnp.max(sol.num_steps))
        for b in range(3):
            np.testing.assert_allclose(np.asarray(sol.ys[b, 1:]), _exact(ts[1:], np.asarray(y0[b]), float(lam[b])), atol=1e-5)
        # one for the first step's start (and, kept, under the conditional when a lane needs one)
        assert len(inverses) < 0.7 * attempts if kept else len(inverses) == attempts
    k = 1e4
    t = np.arange(41) * 0.05
    exact = _turbulent_exact(t, k)
    switches = lambda y, kk: (_turbulent_slope(y[:1], kk), y[:1])  # noqa: E731

    def solve(kk):
        solver = dataclasses.replace(K3, newton=Newton(valves=BalancedValves()), **reuse)
        return fused.integrate_batch(
            _turbulent,
            kk,
            jnp.array([[-1.0]]),
            0.0,
            0.05,
            40,
            solver,
            rtol=1e-6,
            atol=1e-6,
            structure=Structure(LowRank(_turbulent_low_rank, switches, _turbulent_balance)),
        )

    sol = solve(jnp.array([k]))
    assert int(sol.status[0]) == SimulationResult.SUCCESSFUL
    away = t != 1.0
    # Within a hundredth of the tolerance (with a fresh matrix the iteration lands on the
    # equilibrium after the switch, 2.1e-7, exactly; with a kept one 5e-12 off, when written).
    np.testing.assert_allclose(np.asarray(sol.ys[0, away, 0]), exact[away], rtol=1e-6, atol=1e-8)
    with pytest.raises(ValueError, match="not differentiated"):
        jax.jvp(lambda kk: solve(kk).ys, (jnp.array([k]),), (jnp.array([1.0]),))
    with pytest.raises(ValueError, match="MatrixReuse.factor"):
        MatrixReuse(factor=1.0)
    with pytest.raises(ValueError, match="MatrixReuse.steps"):
        MatrixReuse(factor=2.0, steps=0)
    for bad in (dict(method="rodas3", newton=Newton(valves=None)), dict(differentiation=Reverse())):
        with pytest.raises(ValueError, match="matrix_reuse"):
            FusedSolver(matrix_reuse=MatrixReuse(), **bad)


@pytest.mark.slow
def test_wec_low_rank_newton_takes_fewer_steps_for_the_same_solution(params):
    """The compressible model's valve part of the Jacobian (Compressible.low_rank_jacobian) in
    the fused solver, 4 lanes x 20 s from rest at 1e-6: fewer step attempts, fewer rejections,
    and the same solution to within the two solves' own errors, both against a 1e-9 solve
    without the correction (1.3e-3 and 6.9e-4 of the scaled states, i.e. ~1 kPa, when written)."""
    from wecjax.model import Compressible
    from wecjax.simulate import sea_excitation

    model, T = Compressible(), 20.0
    scale = model.state_scale(params)
    exc = jax.vmap(lambda k: sea_excitation(k, wecjax.SeaState(4.25, 9.5), params.body, T + 1.0))(jax.random.split(jax.random.PRNGKey(3), 4))
    u0 = jnp.broadcast_to(model.initial_state(params) / scale, (4, scale.shape[0]))

    def rhs(t, u, e):
        return model.rhs(t, u * scale, (params, e)) / scale

    scaled = mc.scaled_structure(model, params, scale)
    low_rank, slopes, balance = scaled.low_rank.jacobian, scaled.low_rank.switches, scaled.low_rank.balance

    # Each solve one jitted program (called eagerly, its set-up ran as some 80 small programs).
    @functools.partial(jax.jit, static_argnums=(0, 1, 2, 3, 4))
    def solve(tol, lr, sl, bl=None, kept=False):
        extra = dict(matrix_reuse=MatrixReuse(factor=1.5, steps=32)) if kept else {}
        solver = dataclasses.replace(K3, newton=Newton(valves=BalancedValves() if bl is not None else TangentValves()), **extra)
        return fused.integrate_batch(
            rhs,
            exc,
            u0,
            0.0,
            0.01,
            int(T / 0.01),
            solver,
            rtol=tol,
            atol=tol,
            structure=Structure(None if lr is None else LowRank(lr, sl, bl), scaled.linear_block if kept else None),
        )

    ref, plain, corrected = solve(1e-9, None, None), solve(1e-6, None, None), solve(1e-6, low_rank, slopes)
    # The valves at their balance (Compressible.low_rank_balance, in SI units against the scaled
    # states' factors), with the samples check that goes with it: fewer steps again (9108 against
    # 9645 when written), the same solution (5.7e-4 off).
    balanced = solve(1e-6, low_rank, slopes, balance)
    # And keeping the iteration matrix (FusedSolver.matrix_reuse, inverted by blocks as the
    # streaming statistics do): the same solution again.
    kept = solve(1e-6, low_rank, slopes, balance, True)
    for sol in (ref, plain, corrected, balanced, kept):
        assert np.all(np.asarray(sol.status) == SimulationResult.SUCCESSFUL)
    assert int(corrected.num_steps.sum()) < int(plain.num_steps.sum())
    assert int(corrected.num_rejected.sum()) < int(plain.num_rejected.sum())
    assert int(balanced.num_steps.sum()) < int(corrected.num_steps.sum())

    # The error of each sample (its worst state), against the 1e-9 solve. A sample at a valve's
    # opening, where the pressure's slope jumps inside a step, is only as good as the cubic
    # Hermite interpolant across that kink, and it moves with the step's placement: the kept
    # matrix's worst sample was 5.4e-4 or 5.5e-3 off under two XLA code generators, the same
    # code, and the next worst below 1e-3. So all but 0.1 % of the samples (8 of 8004) are held
    # to the solves' own errors, and the worst to 2e-2 of the scaled pressures (20 kPa).
    def err(sol, q=0.999):
        return float(np.quantile(np.max(np.abs(np.asarray(sol.ys - ref.ys)), axis=-1), q))

    for sol in (plain, corrected, balanced, kept):
        assert err(sol) < 5e-3 and err(sol, 1.0) < 2e-2


_A_BLOCK = np.array([[-1500.0, 200.0], [-300.0, -800.0]])


def _with_block(t, u, _):
    # x' = -x|x| + z1 - z2 + cos t, z' = A z + (1, 2) x: a stiff linear block (z) driven by x
    # and felt by x' only.
    x, z = u[0], u[1:]
    return jnp.concatenate([jnp.stack([-x * jnp.abs(x) + z[0] - z[1] + jnp.cos(t)]), jnp.asarray(_A_BLOCK) @ z + jnp.array([1.0, 2.0]) * x])


def _block(a):
    return LinearBlock(indices=(1, 2), columns=jnp.asarray(np.vstack([[1.0, -1.0], a])), input=0, output=0)


def test_block_inverse_matches_numpy():
    rng = np.random.default_rng(2)
    n, b, r = 9, 4, [2, 3, 5, 6]
    w = rng.normal(size=(b, n, n)) + 20.0 * np.eye(n)
    c = [j for j in range(n) if j not in r]
    w[:, np.ix_(r, c)[0], np.ix_(r, c)[1]] = 0.0
    w[:, np.ix_(c, r)[0], np.ix_(c, r)[1]] = 0.0
    w[:, r, 7] = rng.normal(size=(b, len(r)))  # the input's column
    w[:, 4, r] = rng.normal(size=(b, len(r)))  # the output's row
    block = LinearBlock(indices=tuple(r), columns=jnp.zeros((n, len(r))), input=7, output=4)
    inv = np.asarray(fused.block_inverse(jnp.asarray(np.transpose(w, (1, 2, 0))), block))
    np.testing.assert_allclose(np.transpose(inv, (2, 0, 1)), np.linalg.inv(w), rtol=1e-12, atol=1e-14)


def test_linear_block_gives_the_same_solution():
    """A declared linear block (its Jacobian columns given, not differentiated; the Newton
    matrix inverted by blocks): the same solution as without, to the solves' own error against a
    1e-10 solve. Declared with A = 0 instead, the Newton iteration misses the block's stiffness
    (eigenvalues ~ -1e3), fails on long steps, and the solve takes far more of them: the
    declared columns are the ones used."""
    y0 = jnp.array([[1.0, 0.2, -0.1], [-0.5, 0.0, 0.3]])

    def solve(block, tol=1e-6):
        sol = fused.integrate_batch(_with_block, jnp.zeros(2), y0, 0.0, 0.05, 40, K3, rtol=tol, atol=tol, structure=Structure(linear_block=block))
        assert np.all(np.asarray(sol.status) == SimulationResult.SUCCESSFUL)
        return sol

    ref, plain, blocked, wrong = solve(None, 1e-10), solve(None), solve(_block(_A_BLOCK)), solve(_block(np.zeros((2, 2))))
    err = lambda sol: float(np.max(np.abs(np.asarray(sol.ys - ref.ys))))  # noqa: E731
    assert err(plain) < 1e-5 and err(blocked) < 1e-5, (err(plain), err(blocked))
    assert abs(int(blocked.num_steps.sum()) - int(plain.num_steps.sum())) <= 2
    assert int(wrong.num_steps.sum()) > 2 * int(plain.num_steps.sum())
    with pytest.raises(ValueError, match="columns"):
        solve(_block(_A_BLOCK)._replace(columns=jnp.zeros((3, 3))))
    with pytest.raises(ValueError, match="indices"):
        solve(_block(_A_BLOCK)._replace(indices=(1, 3)))
    with pytest.raises(ValueError, match="outside"):
        solve(_block(_A_BLOCK)._replace(input=1))


def test_settings_that_cannot_work_together_are_refused_when_built():
    # A Rosenbrock method has no iteration matrix to keep.
    with pytest.raises(ValueError, match="Kvaerno"):
        FusedSolver(method="rodas3", matrix_reuse=MatrixReuse())
    with pytest.raises(ValueError, match="Valves"):
        Newton(valves="balanced")
    with pytest.raises(ValueError, match="FusedSolver.differentiation"):
        FusedSolver(differentiation="reverse")


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="u0"):
        fused.integrate_batch(_f, jnp.array([-1.0]), jnp.array([1.0, 0.5]), 0.0, 0.1, 5, K3, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="positive"):
        fused.integrate_batch(_f, jnp.array([-1.0]), jnp.array([[1.0, 0.5]]), 0.0, -0.1, 5, K3, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="method"):
        FusedSolver(method="euler")
    with pytest.raises(ValueError, match="max_samples_per_step"):
        FusedSolver(max_samples_per_step=1)
    with pytest.raises(ValueError, match="solve_length"):
        Batching(solve_length=0.0)
    with pytest.raises(ValueError, match="steps_per_write"):
        Batching(steps_per_write=-1)
    for iterations in (1, None, 2.0):
        with pytest.raises(ValueError, match="sensitivity_iterations"):
            Newton(sensitivity_iterations=iterations)
        with pytest.raises(ValueError, match="Newton.iterations"):
            Newton(iterations=iterations)
    with pytest.raises(ValueError, match="threshold"):
        fused.request_loop_kernels(0, environ={})
    for lanes in (0, 2.5):
        with pytest.raises(ValueError, match="max_lanes"):
            Batching(max_lanes=lanes)


def test_an_ensemble_is_grouped_as_evenly_as_the_lane_limit_allows():
    # ceil(batch / max_lanes) groups, of ceil(batch / groups) lanes: 17 realizations in groups of
    # at most 8 are 3 groups of 6 (the last holding 5 and one repeat), not 8 + 8 + 1.
    assert Batching(max_lanes=8).groups(16) == (2, 8)
    assert Batching(max_lanes=8).groups(17) == (3, 6)
    assert Batching(max_lanes=2).groups(3) == (2, 2)
    assert Batching(max_lanes=8).groups(5) == (1, 5)
    assert Batching(max_lanes=None).groups(100) == (1, 100)


def test_grouped_sample_writes_give_the_solution_of_a_write_per_step():
    # steps_per_write only regroups the loop (attempts in an inner loop, their samples scattered
    # after it): the same steps, samples and statuses, also when a lane stops at an event inside
    # a group and when the last group is cut short (5 does not divide the attempts).
    y0 = jnp.array([[1.0, 0.5], [2.0, -0.3], [1.0, 0.2]])
    lam = jnp.array([LAM, -5.0, -1.0])

    def below(y, lam):  # only the last lane's (lam = -1), at t = 2/3
        return (y[0] < 0.6) & (lam > -2.0)

    out = {}
    for k in (0, 1, 5, 32):
        sol = jax.jit(
            lambda y: fused.integrate_batch(
                _f, lam, y, 0.0, 0.05, 40, FusedSolver(method="kvaerno3", batching=Batching(steps_per_write=k)), rtol=1e-6, atol=1e-6, event=below
            )
        )(y0)
        out[k] = sol
    assert list(np.asarray(out[0].status)) == [SimulationResult.SUCCESSFUL, SimulationResult.SUCCESSFUL, SimulationResult.EVENT]
    for k in (1, 5, 32):
        np.testing.assert_array_equal(np.asarray(out[k].status), np.asarray(out[0].status))
        np.testing.assert_array_equal(np.asarray(out[k].num_steps), np.asarray(out[0].num_steps))
        np.testing.assert_allclose(np.asarray(out[k].ys), np.asarray(out[0].ys), rtol=1e-12, atol=1e-14, equal_nan=True)


LOOP_KERNEL_CHILD = r"""
import json, sys
import numpy as np
from wecjax import fused
from wecjax.fused import Batching, FusedSolver
assert fused.request_loop_kernels()
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
sys.path.insert(0, sys.argv[1])
from test_fused import _exact, _f
y0 = np.array([[1.0, 0.5], [2.0, -0.3], [0.5, 0.0]])
lam = jnp.array([-50.0, -5.0, -0.5])
out = {"active": fused.loop_kernels_active()}
for k in (0, 32):
    solve = jax.jit(lambda y: fused.integrate_batch(_f, lam, y, 0.0, 0.05, 40, FusedSolver(method="kvaerno3", batching=Batching(steps_per_write=k)),
                                                      rtol=1e-8, atol=1e-8))
    compiled = solve.lower(jnp.asarray(y0)).compile()
    sol = compiled(jnp.asarray(y0))
    ts = 0.05 * np.arange(41)
    err = max(float(np.max(np.abs(np.asarray(sol.ys[i]) - _exact(ts, y0[i], float(lam[i]))))) for i in range(3))
    out[k] = {"hoisted": compiled.as_text().count("xla_cpu_small_call"), "error": err, "done": bool(np.all(np.asarray(sol.status) == 0))}
# Forward mode with a tangent per lane: the tangents' mat-vecs must not become library fusions
# (YNNPACK), which the hoisting refuses; the loop is then hoisted as in the forward solve.
y9, lam9 = jnp.asarray(np.tile(y0, (3, 1))), jnp.tile(lam, 3)
total = lambda lam: jnp.sum(fused.integrate_batch(_f, lam, y9, 0.0, 0.05, 40, FusedSolver(method="kvaerno3", batching=Batching(steps_per_write=32)),
                                                    rtol=1e-8, atol=1e-8).ys[:, -1] ** 2)
text = jax.jit(jax.jacfwd(total)).lower(lam9).compile().as_text()
out["jacfwd"] = {"hoisted": text.count("xla_cpu_small_call"), "library_fusions": text.count("ynn_fusion")}
print(json.dumps(out))
"""


@pytest.mark.slow
def test_requested_loop_kernels_compile_the_inner_loop_whole_with_the_same_solution():
    # In a fresh process that asks for loop kernels before JAX starts (as `wecjax run`
    # does), the grouped loop is compiled as one kernel (a hoisted call in the program) and
    # the one-loop form, whose body scatters, is not; both stay on the closed form. In both,
    # the stages' Newton loops past the unrolled iterations are hoisted too, so the grouped
    # form has one hoisted call more. A scatter creeping into the step would show here as
    # the same count for both.
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run([sys.executable, "-c", LOOP_KERNEL_CHILD, str(Path(__file__).parent)], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["active"]
    assert out["32"]["hoisted"] == out["0"]["hoisted"] + 1, out
    assert out["jacfwd"]["hoisted"] >= 1 and out["jacfwd"]["library_fusions"] == 0, out
    for k in ("0", "32"):
        assert out[k]["done"] and out[k]["error"] < 1e-6, out
    env = {}
    assert fused.request_loop_kernels(environ=env) and fused.xla.LOOP_KERNEL_OPTION in env["XLA_FLAGS"]
    # Here the backend is running: too late, so nothing is changed.
    before = os.environ.get("XLA_FLAGS")
    jax.devices()
    assert not fused.request_loop_kernels() and os.environ.get("XLA_FLAGS") == before
    # A user's own backend options and YNNPACK choice are kept; the threshold joins the options.
    mine = {"XLA_FLAGS": "--xla_backend_extra_options=other=1 --xla_cpu_experimental_ynn_fusion_type=dot"}
    assert fused.request_loop_kernels(environ=mine)
    assert mine["XLA_FLAGS"] == (f"--xla_backend_extra_options=other=1,{fused.xla.LOOP_KERNEL_OPTION}={1 << 30} --xla_cpu_experimental_ynn_fusion_type=dot")
    own = {"XLA_FLAGS": f"--xla_backend_extra_options={fused.xla.LOOP_KERNEL_OPTION}=4096"}
    assert fused.request_loop_kernels(environ=own)
    assert own["XLA_FLAGS"] == f"--xla_backend_extra_options={fused.xla.LOOP_KERNEL_OPTION}=4096 {fused.xla.YNN_OFF}"


@pytest.mark.slow
def test_one_realization_through_wear_statistics_is_its_lane_of_the_ensemble(params):
    # The fused ensemble's sums against the diffrax path's are checked where the production
    # solvers run (tests/test_wear.py, a study with each solver) and through the design
    # objective (tests/test_design.py, the fused solver's J against the diffrax path's).
    sea = wecjax.SeaState(4.25, 9.5)
    levels = mc.default_levels(params, 0.25)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    settings = mc.StreamSettings(duration=50.0, t_start=25.0, chunk=25.0, rtol=1e-7, atol=1e-7)
    ens = mc.ensemble_statistics(params, sea, keys, levels, settings=settings, solver=K3)
    assert np.all(np.asarray(ens.result) == 0)
    # Not bit for bit: XLA vectorises a batch of 1 and of 2 differently (last-digit differences,
    # which the adaptive steps carry on); measured 2e-9.
    one = mc.wear_statistics(params, wecjax.waves.realize(keys[1], sea), levels, settings=settings, solver=K3)
    np.testing.assert_allclose(float(one.ring), float(ens.ring[1]), rtol=1e-7)
    np.testing.assert_allclose(float(one.energy), float(ens.energy[1]), rtol=1e-7)


@pytest.mark.slow
def test_a_solve_over_several_chunks_keeps_the_chunks_before_a_failure(params):
    # With a short cylinder (L = 1.2 m) two of three pistons reach a cylinder end, in the third
    # and fourth 10 s chunk. One solve over all four chunks (solve_length 40 s) must fold the
    # chunks before each failure and stop there, as one solve per chunk does; the sums then
    # agree to the solver's accuracy (different step sequences, same equations). The solve over
    # four chunks also runs in groups of at most 2 lanes (2 + 1, the last realization repeated to
    # fill the second group), which must keep each realization's outcome in its place.
    import equinox as eqx

    short = eqx.tree_at(lambda q: q.cylinder.half_length, params, 1.2)
    settings = mc.StreamSettings(duration=40.0, t_start=0.0, chunk=10.0, rtol=1e-6, atol=1e-6, soft_width=None)
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    levels = mc.default_levels(params, 0.25)
    per_chunk_solver = dataclasses.replace(K3, batching=Batching(solve_length=10.0, max_lanes=None, steps_per_write=0))
    spanning_solver = dataclasses.replace(K3, batching=Batching(solve_length=40.0, max_lanes=2, steps_per_write=0))
    assert spanning_solver.batching.chunks_per_solve(settings.n_chunks, settings.chunk) == 4
    per_chunk, spanning = (
        jax.device_get(mc.ensemble_statistics(short, wecjax.SeaState(4.25, 9.5), keys, levels, settings=settings, solver=solver))
        for solver in (per_chunk_solver, spanning_solver)
    )
    piston = int(SimulationResult.PISTON_AT_CYLINDER_END)
    np.testing.assert_array_equal(spanning.result, [0, piston, piston])
    np.testing.assert_array_equal(spanning.result, per_chunk.result)
    np.testing.assert_allclose(spanning.time, [40.0, 20.0, 30.0], rtol=1e-12)  # whole chunks before the failure
    np.testing.assert_array_equal(spanning.time, per_chunk.time)
    np.testing.assert_allclose(spanning.ring, per_chunk.ring, rtol=1e-5)
    np.testing.assert_allclose(spanning.crossings, per_chunk.crossings, atol=1)


@pytest.mark.slow
def test_forward_mode_wear_sensitivities_match_central_differences(params):
    # d(wear sums)/d(half-length coordinate) by jax.jvp through the fused solver against central
    # differences of the same solver, 4 realizations x 50 s, with the valve-aware iteration. The
    # valve events make some Newton iterations converge early; the stage tangents come from the
    # staggered iterations at the converged stages (fused.staggered_newton). (Frozen alongside
    # the primal when tangents went through the Newton iterations, lane 1's sums were 1-12 % off.)
    from wecjax import design as dz

    sea = wecjax.SeaState(4.25, 9.5)
    levels = jnp.asarray(mc.default_levels(params, 0.05))
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    settings = mc.StreamSettings(duration=50.0, t_start=0.0, chunk=50.0, soft_width=0.02, rtol=1e-6, atol=1e-6)
    x0 = dz.Design.of(params, ["cylinder.half_length"]).u["cylinder.half_length"]

    def sums(x):
        p = dz.to_params(dz.Design(u={"cylinder.half_length": x}), params)
        s = mc.ensemble_statistics(p, sea, keys, levels, settings=settings, solver=K3)
        return jnp.stack([s.ring, s.energy, s.sliding, jnp.sum(s.soft_pressure_at_crossings, axis=-1)], axis=-1)

    jvp = jax.jit(lambda x: jax.jvp(sums, (x,), (jnp.ones_like(x),)))
    _, tangent = jvp(x0)
    f = lambda x: jvp(x)[0]  # noqa: E731  (the differences from the same program's values)
    fd = [np.asarray((f(x0 + h) - f(x0 - h)) / (2 * h)) for h in (3e-3, 3e-4)]
    tangent = np.asarray(tangent)
    # Ring, energy, sliding to 1 %, the soft pressure sums (whose differences move by ~1 % with h) to 2 %.
    np.testing.assert_allclose(fd[0], fd[1], rtol=2e-2)
    np.testing.assert_allclose(tangent[:, :3], fd[1][:, :3], rtol=1e-2)
    np.testing.assert_allclose(tangent[:, 3], fd[1][:, 3], rtol=2e-2)


def test_presets_for_model_follow_the_model_and_the_tolerance_alone():
    """wecjax.fused.presets.for_model: Kvaerno3 for the incompressible model; for the compressible
    one FusedSolver() (what wecjax run runs: Kvaerno4, 3 valve-aware iterations, the plain
    estimate, fresh matrices) at 2e-5 and tighter, and above it Kvaerno3 with 5 iterations landing
    each valve on its balance, the samples check, X and V at a tenth of the tolerance, the filtered
    estimate and kept matrices. Whether loop kernels are on changes none of it (they change no
    number); an unknown model is refused."""
    from wecjax.fused import presets

    assert presets.for_model("incompressible", 1e-4) == presets.for_model("incompressible", 1e-7) == presets.INCOMPRESSIBLE
    assert presets.INCOMPRESSIBLE.method == "kvaerno3"
    tight = presets.for_model("compressible", 1e-6)
    assert tight == FusedSolver() == presets.RUN
    assert tight.method == "kvaerno4" and tight.newton == Newton(iterations=3, valves=TangentValves(check_samples=False))
    assert tight.controller == StepController() and tight.matrix_reuse is None
    loose = presets.for_model("compressible", 1e-4)
    assert loose.method == "kvaerno3" and loose.newton == Newton(iterations=5, valves=BalancedValves(check_samples=True))
    assert loose.controller.filter_error and loose.controller.state_tolerance_factors == ((0, 0.1), (1, 0.1))
    assert loose.matrix_reuse == MatrixReuse(factor=1.5, steps=32)
    assert presets.for_model("compressible", 2e-5) == tight and presets.for_model("compressible", 5e-5) == loose
    assert not presets.OPTIMISE.reverse and presets.OPTIMISE_REVERSE.reverse and presets.OPTIMISE.newton.valves is None
    with pytest.raises(ValueError, match="model_name"):
        presets.for_model("rigid", 1e-6)


@pytest.mark.parametrize("steps_per_write", [0, 4])
def test_reverse_mode_gradient_matches_closed_form_and_forward_mode(steps_per_write):
    # J = sum over the samples of weights times the states, for lanes with their own lam (an
    # argument) and a rate scale s (closed over by the rhs, at s = 1). Closed forms, as above:
    # dJ/dlam = sum_t w1 y1(0) t e^(lam t), dJ/dy0(0) = sum_t w0 / (1 + y0(0) t)^2,
    # dJ/ds = sum_lanes lam dJ/dlam. The lanes take different numbers of steps, so the reverse
    # pass also runs lanes that have no step left.
    y0 = np.array([[1.0, 0.5], [2.0, -0.3], [0.5, 0.8]])
    lam = np.array([LAM, -5.0, -0.5])
    ts = 0.05 * np.arange(41)
    w = np.stack([np.cos(3 * ts), 1.0 + ts], axis=-1)  # (41, 2)

    def objective(solver, lm, u, s):
        rhs = lambda t, y, a: _f(t, y, s * a)  # noqa: E731
        ys = fused.integrate_batch(rhs, lm, u, 0.0, 0.05, 40, solver, rtol=1e-8, atol=1e-8).ys
        return jnp.sum(ys * w[None])

    reverse = FusedSolver(method="kvaerno3", batching=Batching(steps_per_write=steps_per_write), differentiation=Reverse())
    forward = FusedSolver(method="kvaerno3", batching=Batching(steps_per_write=steps_per_write))
    inputs = (jnp.asarray(lam), jnp.asarray(y0), jnp.asarray(1.0))
    value, (g_lam, g_u, g_s) = jax.jit(jax.value_and_grad(lambda *x: objective(reverse, *x), argnums=(0, 1, 2)))(*inputs)
    f_lam, f_u, f_s = jax.jit(jax.jacfwd(lambda *x: objective(forward, *x), argnums=(0, 1, 2)))(*inputs)
    assert float(value) == float(objective(forward, *inputs))
    want_lam = np.sum(w[None, :, 1] * y0[:, 1:2] * ts * np.exp(lam[:, None] * ts), axis=1)
    want_u0 = np.sum(w[None, :, 0] / (1.0 + y0[:, :1] * ts) ** 2, axis=1)
    np.testing.assert_allclose(np.asarray(g_lam), want_lam, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(g_u)[:, 0], want_u0, rtol=1e-6)
    assert float(g_s) == pytest.approx(float(np.sum(lam * want_lam)), rel=1e-5)
    # The transpose of forward mode's tangent map along the same steps: equal to rounding.
    for g, f in ((g_lam, f_lam), (g_u, f_u), (g_s, f_s)):
        np.testing.assert_allclose(np.asarray(g), np.asarray(f), rtol=1e-11, atol=1e-11)


def _jacobian_f(t, y, lam):
    # d _f / dy by hand
    zero = jnp.zeros_like(y[0])
    return jnp.stack([jnp.stack([-2.0 * y[0], zero]), jnp.stack([zero, lam + zero])])


@pytest.mark.slow
@pytest.mark.parametrize("method", ["kvaerno3", "rodas3"])
def test_a_hand_formed_jacobian_gives_the_solution_and_gradients_of_the_tangents(method):
    # integrate_batch's `jacobian` instead of forward-mode tangents through the rhs: the same
    # matrices to rounding, so the same steps and samples; forward- and reverse-mode gradients
    # through it still match the closed form (Rosenbrock: df/dt by one tangent along t).
    y0 = jnp.asarray([[1.0, 0.5], [2.0, -0.3]])
    lam = jnp.asarray([LAM, -5.0])
    ts = 0.05 * np.arange(41)
    w = np.stack([np.cos(3 * ts), 1.0 + ts], axis=-1)

    def solve(solver, lm, jac):
        return fused.integrate_batch(_f, lm, y0, 0.0, 0.05, 40, solver, rtol=1e-8, atol=1e-8, structure=Structure(jacobian=jac))

    tangents = solve(FusedSolver(method=method, batching=Batching(steps_per_write=0)), lam, None)
    by_hand = solve(FusedSolver(method=method, batching=Batching(steps_per_write=0)), lam, _jacobian_f)
    np.testing.assert_array_equal(np.asarray(by_hand.num_steps), np.asarray(tangents.num_steps))
    np.testing.assert_allclose(np.asarray(by_hand.ys), np.asarray(tangents.ys), rtol=1e-12, atol=1e-13)
    objective = lambda solver, lm, jac: jnp.sum(solve(solver, lm, jac).ys * w[None])  # noqa: E731
    forward = jax.jacfwd(lambda lm: objective(FusedSolver(method=method, batching=Batching(steps_per_write=0)), lm, _jacobian_f))(lam)
    np.testing.assert_allclose(
        np.asarray(forward),
        np.asarray(jax.jacfwd(lambda lm: objective(FusedSolver(method=method, batching=Batching(steps_per_write=0)), lm, None))(lam)),
        rtol=1e-10,
        atol=1e-12,
    )
    if method == "kvaerno3":
        # (A Rosenbrock step's solution depends on J itself, which is held fixed, so its tangent is
        # not the closed form's; an ESDIRK's J is only its Newton matrix.)
        want = np.sum(w[None, :, 1] * np.asarray(y0)[:, 1:2] * ts * np.exp(np.asarray(lam)[:, None] * ts), axis=1)
        np.testing.assert_allclose(np.asarray(forward), want, rtol=1e-5)
        reverse = jax.grad(lambda lm: objective(FusedSolver(method=method, differentiation=Reverse(), batching=Batching(steps_per_write=0)), lm, _jacobian_f))(
            lam
        )
        np.testing.assert_allclose(np.asarray(reverse), np.asarray(forward), rtol=1e-11, atol=1e-11)


def test_reverse_mode_record_overflow_gives_a_nan_gradient():
    # Fewer recorded steps than accepted ones: the value stands, the gradient says it is unknown.
    solver = dataclasses.replace(K3, differentiation=Reverse(record_per_sample=0.5, record_extra=0))
    y0 = jnp.array([[1.0, 0.5]])

    def objective(lm):
        return jnp.sum(fused.integrate_batch(_f, lm, y0, 0.0, 0.05, 40, solver, rtol=1e-8, atol=1e-8).ys)

    value, grad = jax.value_and_grad(objective)(jnp.array([LAM]))
    assert np.isfinite(float(value)) and np.isnan(float(grad[0]))


def test_reverse_mode_settings_are_checked():
    with pytest.raises(ValueError, match="differentiation"):
        FusedSolver(differentiation="adjoint")
    with pytest.raises(ValueError, match="record_per_sample"):
        Reverse(record_per_sample=0.0)
    for bad in (-1, 2.5):
        with pytest.raises(ValueError, match="Reverse.record_extra"):
            Reverse(record_extra=bad)
    with pytest.raises(ValueError, match="trace_steps"):
        fused.integrate_batch(
            _f,
            jnp.array([LAM]),
            jnp.array([[1.0, 0.5]]),
            0.0,
            0.05,
            4,
            dataclasses.replace(K3, differentiation=Reverse()),
            rtol=1e-6,
            atol=1e-6,
            trace_steps=10,
        )


@pytest.mark.slow
def test_reverse_mode_gradient_of_a_lane_stopped_by_an_event_matches_forward_mode():
    # A lane that stops at an event (y0 = 1/(1 + t) < 0.6 at t = 2/3) keeps its samples up to
    # the event, NaN after; the gradient of what it wrote, and of a lane that runs to the end,
    # is forward mode's, transposed.
    y0 = jnp.array([[1.0, 0.5], [2.0, 0.8]])

    def below(y, lam):  # for the first lane only
        return (y[0] < 0.6) & (lam > -2.0)

    def objective(solver, lm):
        ys = fused.integrate_batch(_f, lm, y0, 0.0, 0.1, 20, solver, rtol=1e-8, atol=1e-8, event=below).ys
        return jnp.sum(jnp.where(jnp.isfinite(ys), jnp.cos(ys), 0.0))

    lam = jnp.array([-1.0, -3.0])
    grad = jax.grad(lambda lm: objective(dataclasses.replace(K3, differentiation=Reverse()), lm))(lam)
    fwd = jax.jacfwd(lambda lm: objective(K3, lm))(lam)
    sol = fused.integrate_batch(_f, lam, y0, 0.0, 0.1, 20, K3, rtol=1e-8, atol=1e-8, event=below)
    assert np.asarray(sol.status).tolist() == [SimulationResult.EVENT, SimulationResult.SUCCESSFUL]
    assert np.all(np.asarray(grad) != 0)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(fwd), rtol=1e-11)


@pytest.mark.parametrize("method", ["kvaerno4", "rodas3"])
def test_reverse_mode_equals_forward_mode_for_the_other_methods(method):
    # The Kvaerno3 test above covers the closed forms; here the other tableaus' adjoints against
    # their forward modes (Rosenbrock stages have no Newton iteration: plain JAX transposes them).
    y0 = jnp.array([[1.0, 0.5], [2.0, -0.3]])

    def objective(solver, lm):
        return jnp.sum(jnp.sin(fused.integrate_batch(_f, lm, y0, 0.0, 0.05, 40, solver, rtol=1e-8, atol=1e-8).ys))

    lam = jnp.array([LAM, -5.0])
    grad = jax.grad(lambda lm: objective(FusedSolver(method=method, differentiation=Reverse(), batching=Batching(steps_per_write=0)), lm))(lam)
    fwd = jax.jacfwd(lambda lm: objective(FusedSolver(method=method, batching=Batching(steps_per_write=0)), lm))(lam)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(fwd), rtol=1e-11)
