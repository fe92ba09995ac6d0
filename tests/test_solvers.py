"""wecjax.solvers: the Rosenbrock solvers (order, error estimate, stability, the WEC model) and
the iterating chord root finder of kvaerno3() (its stopping rule, the WEC model, gradients)."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from helpers import chord_decision, recorded_solve, sea
from wecjax.solvers import IteratingChord, Rodas3, Ros3p, kvaerno3, kvaerno3_gauss_jordan

LAM = -2.0


def _f(t, y, args):
    # y0' = -y0^2 and y1' = LAM (y1 - sin t) + cos t (a time-dependent forcing, so df/dt is
    # exercised): y0 = 1 / (1 + t), y1 = sin t + y1(0) exp(LAM t).
    return jnp.stack([-(y[0] ** 2), LAM * (y[1] - jnp.sin(t)) + jnp.cos(t)])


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


@pytest.mark.slow
@pytest.mark.parametrize("solver", [Rodas3, Ros3p, pytest.param(kvaerno3_gauss_jordan, id="Kvaerno3-GaussJordan")])
def test_wec_solution_agrees_with_kvaerno3(params, solver):
    exc = wecjax.sea_excitation(jax.random.PRNGKey(2), wecjax.SeaState(4.25, 9.5), params.body, 12.0)
    ref = wecjax.simulate(params, exc, t1=12.0, save_dt=0.1, rtol=1e-9, atol=1e-9, max_steps=400_000)
    sol = wecjax.simulate(params, exc, t1=12.0, save_dt=0.1, rtol=1e-8, atol=1e-8, solver=solver(), max_steps=400_000)
    assert int(ref.result) == 0
    assert int(sol.result) == 0
    assert float(jnp.max(jnp.abs(sol.state("X") - ref.state("X")))) < 1e-5
    assert float(jnp.max(jnp.abs(sol.state("P_A") - ref.state("P_A")))) < 2e3  # Pa
    assert float(jnp.max(jnp.abs(ref.state("X")))) > 0.3  # the buoy moved


def test_iterating_chord_iterates_on_where_the_iteration_contracts():
    """IteratingChord's rule (diffrax's pull request 754), case by case, from the iteration's
    estimated remaining error d rate / (1 - rate) with rate = d / d_before, in units of the
    tolerance, against kappa = 0.01: converged -> stop; contracting but not yet converged -> go
    on (where diffrax 0.7.2's VeryChord fails, which only the converged case is checked
    against, since that release's rule is the one replaced); rate over 2 or an update that is
    not finite -> fail; nothing is decided after one iteration; an update at rounding level
    stops."""
    import optimistix as optx

    chord = IteratingChord(rtol=1e-9, atol=1e-9, norm=optx.rms_norm)
    cases = {
        (2, 1e-3, 1.0): "stop",  # estimate 1e-3 < kappa
        (2, 0.0617, 0.1181): "go on",  # estimate 0.067 > kappa, rate 0.52
        (3, 0.5, 1.0): "go on",  # estimate 0.5, rate 0.5
        (2, 0.13, 0.04): "fail",  # rate 3.25
        (2, 5.0, 1.0): "fail",  # rate 5
        (2, np.inf, 1.0): "fail",
        (1, 0.01, np.inf): "go on",
        (2, 1e-17, 1e-17): "stop",  # rate 1, but the update is at rounding level
    }
    for (step, size, prev), want in cases.items():
        assert chord_decision(chord, step, size, prev) == want, (step, size, prev)
    assert chord_decision(diffrax.VeryChord(rtol=1e-9, atol=1e-9, norm=optx.rms_norm), 2, 1e-3, 1.0) == "stop"


@pytest.mark.parametrize("bad", [1, 0, 2.5, None])
def test_kvaerno3_refuses_fewer_than_two_iterations(bad):
    assert kvaerno3(5).root_find_max_steps == 5
    with pytest.raises(ValueError, match="root_find_max_steps"):
        kvaerno3(bad)


@pytest.mark.slow
def test_kvaerno3_with_the_iterating_chord_rejects_fewer_steps_and_replays(params):
    """The same WEC solve with diffrax's Kvaerno3 and with wecjax.solvers.kvaerno3(): the same
    solution to the tolerance, with fewer rejected steps (a stage that a third iteration
    converges no longer rejects its step); and the reverse-mode replay (wecjax.adjoint, whose
    stage solves stop by the chord's rule) finishes along the recorded steps, on the recorded
    trajectory. (The replay's VJP does not depend on the chord: test_simulate.py checks it.)"""
    t1, tol = 2.0, 1e-8
    exc = sea(params, t1=t1)
    ref = wecjax.simulate(params, exc, t1=t1, save_dt=0.25, rtol=tol, atol=tol, max_steps=20_000)
    assert bool(ref.ok)

    rec = recorded_solve(params, exc, ref.ts, tol=tol, solver=kvaerno3(), max_steps=20_000)
    assert bool(rec.ok)
    ys = rec.ys
    scale = np.asarray(wecjax.Compressible().state_scale(params))
    np.testing.assert_allclose(np.asarray(ys) / scale, np.asarray(ref.ys) / scale, rtol=0, atol=1e-5)
    # 139 and 76 rejected steps when written (67 with up to 10 iterations per stage)
    assert int(rec.stats["num_rejected_steps"]) < 0.8 * int(ref.num_rejected_steps)

    replayed, replay_stats, finished = jax.jit(rec.replay)(rec.states)
    assert bool(finished)
    assert int(replay_stats["num_accepted_steps"]) == int(jnp.sum(jnp.isfinite(rec.step_ts)))
    assert float(jnp.max(jnp.abs(replayed - ys) / scale)) < 1e-9


def test_gauss_jordan_solves_transposes_and_differentiates_as_numpy():
    """wecjax.solvers.GaussJordan through lineax against numpy: a solve, a solve of the
    transpose, the gradient of a solve in the matrix (lineax's implicit rule, through the
    transposed solve) and a vmapped batch; on a diagonally dominant 13 x 13 matrix, as the
    Newton matrix I - h gamma J is for small h."""
    import lineax as lx

    from wecjax.solvers import GaussJordan

    rng = np.random.default_rng(0)
    a = 5.0 * np.eye(13) + rng.normal(size=(13, 13))
    b = rng.normal(size=13)

    def solve(m, v):
        return lx.linear_solve(lx.MatrixLinearOperator(m), v, GaussJordan()).value

    np.testing.assert_allclose(solve(jnp.asarray(a), jnp.asarray(b)), np.linalg.solve(a, b), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(
        lx.linear_solve(lx.MatrixLinearOperator(jnp.asarray(a)).T, jnp.asarray(b), GaussJordan()).value, np.linalg.solve(a.T, b), rtol=1e-12, atol=1e-14
    )
    x = np.linalg.solve(a, b)
    # d(|x|^2)/dA = -A^-T (2x) x^T
    want = -np.outer(np.linalg.solve(a.T, 2 * x), x)
    np.testing.assert_allclose(jax.grad(lambda m: jnp.sum(solve(m, jnp.asarray(b)) ** 2))(jnp.asarray(a)), want, rtol=1e-10, atol=1e-14)
    batch = jax.vmap(solve)(jnp.stack([a, 2 * a]), jnp.stack([b, b]))
    np.testing.assert_allclose(batch[1], x / 2, rtol=1e-12, atol=1e-14)
