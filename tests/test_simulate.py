"""The public simulate API: vmap, jit, grad, failure reporting, input validation."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from helpers import chord_decision, recorded_solve, sea


@pytest.mark.slow
def test_vmap_over_wave_keys(params):
    t1 = 5.0
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    excs = jax.vmap(wecjax.sea_excitation, in_axes=(0, None, None, None))(keys, wecjax.SeaState(4.25, 9.5), params.body, t1)
    sols = jax.vmap(lambda e: wecjax.simulate(params, e, t1=t1, save_dt=0.5))(excs)
    assert sols.ys.shape == (3, 11, 13)
    assert sols.result.shape == (3,) and sols.num_steps.shape == (3,)
    assert bool(jnp.all(sols.ok))
    x = np.asarray(sols.ys[:, :, 0])
    assert not np.allclose(x[0], x[1])  # different seas
    # Each member equals its own un-vmapped solve, to the solver tolerance (batched linear
    # algebra rounds differently, which can flip a step acceptance).
    one = wecjax.simulate(params, jax.tree_util.tree_map(lambda a: a[1], excs), t1=t1, save_dt=0.5)
    scale = np.asarray(wecjax.Compressible().state_scale(params))
    np.testing.assert_allclose(np.asarray(sols.ys[1]) / scale, np.asarray(one.ys) / scale, rtol=1e-5, atol=1e-5)


def test_jit_through_public_api(params):
    t1 = 5.0
    exc = sea(params, t1=t1)
    f = jax.jit(lambda p, e: wecjax.simulate(p, e, t1=t1, save_dt=0.5).ys[-1, 0])
    # Equal to the solver tolerance: XLA fuses the jitted graph differently, and a rounding
    # difference can flip a step acceptance.
    eager = float(wecjax.simulate(params, exc, t1=t1, save_dt=0.5).ys[-1, 0])
    assert float(f(params, exc)) == pytest.approx(eager, abs=5e-5)


def _objective(params, exc, t1, rtol=1e-7, adjoint=None):
    sol = wecjax.simulate(params, exc, t1=t1, save_dt=0.25, rtol=rtol, atol=rtol, max_steps=20_000, adjoint=adjoint)
    return jnp.mean(sol.state("X") ** 2) + 1e-14 * jnp.mean(sol.state("P_A") ** 2)


def test_the_replays_stopping_rule_accepts_an_update_under_the_tolerance():
    """wecjax.adjoint.ReplayChord on iteration states (iteration, scaled size of the last
    update, of the one before), around diffrax 0.7.2's VeryChord (simulate's default) and
    wecjax.solvers.IteratingChord: it stops where the chord converges; from the second iteration
    on it also stops, successfully, where the chord would fail but the update is under the
    tolerance (the VeryChord cases marked so; the first is the replayed step at t = 0.72 s of
    the test below, whose updates cycled around a kink); where the chord iterates on, so does
    the replay; a large update is iterated on, a non-finite one fails. (diffrax 0.7.2 fails every
    second iteration that has not converged; diffrax's pull request 754, merged after that
    release, iterates on there instead, as IteratingChord does, so only the converged case is
    checked against VeryChord itself.)"""
    import optimistix as optx

    from wecjax import adjoint
    from wecjax.solvers import IteratingChord

    tols = dict(rtol=1e-9, atol=1e-9, norm=optx.rms_norm)
    cases = {  # (iteration, update, update before): the replay's decision around each chord
        diffrax.VeryChord(**tols): {
            (2, 0.0617, 0.1181): "stop",  # VeryChord's error estimate 0.067 > kappa = 0.01: VeryChord fails
            (2, 0.13, 0.04): "stop",  # "diverging" (rate > 2), but within the tolerance
            (2, 1e-3, 1.0): "stop",  # converged by VeryChord's test
            (2, 5.0, 1.0): "go on",
            (2, np.inf, 1.0): "fail",
            (1, 0.01, np.inf): "go on",  # after one iteration nothing is decided
        },
        IteratingChord(**tols): {
            (2, 0.0617, 0.1181): "go on",  # the chord iterates on, so the replay does
            (2, 0.13, 0.04): "stop",  # the chord fails (rate > 2), but within the tolerance
            (2, 1e-3, 1.0): "stop",
            (2, 5.0, 1.0): "go on",
            (2, np.inf, 1.0): "fail",
            (1, 0.01, np.inf): "go on",
        },
    }
    for chord, table in cases.items():
        rule = adjoint.ReplayChord(chord)
        for (step, size, prev), want in table.items():
            assert chord_decision(rule, step, size, prev) == want, (type(chord).__name__, step, size, prev)
    assert chord_decision(diffrax.VeryChord(**tols), 2, 1e-3, 1.0) == "stop"


@pytest.mark.slow
def test_the_replay_finishes_where_rounding_moves_a_stage_solve_across_its_stopping_test(params):
    """The gradient's replay (wecjax.adjoint) starts each step from the recorded state, but it is
    another compiled program, so its stage solves can differ from the forward pass's by rounding.
    Here the recorded states are perturbed by 1e-15 and 1e-13 (relative, random signs; four
    draws each), standing in for that: every replay finishes, with the forward pass's steps, on
    its trajectory. With diffrax's own stopping rule (before ReplayChord), of 24 replays of this
    solve perturbed by 1e-15, 1e-14 and 1e-13 (eight draws each) 17 stopped at a step the
    forward pass took, which makes the gradient NaN, when the test ran alone; run after
    test_vmap_over_wave_keys in the same process, none did (the forward pass then compiles to
    other rounding: the failure is a matter of last digits, and so is where it happens)."""
    ts = jnp.asarray(0.25 * np.arange(5))
    rec = recorded_solve(params, sea(params, t1=1.0), ts, tol=1e-9, solver=diffrax.Kvaerno3(), max_steps=4000)
    assert bool(rec.ok)
    ys, count = rec.ys, int(jnp.sum(jnp.isfinite(rec.step_ts)))
    size = jnp.repeat(jnp.asarray([1e-15, 1e-13]), 4)[:, None, None]
    perturbed = rec.states * (1 + size * jax.random.rademacher(jax.random.PRNGKey(0), (8,) + rec.states.shape, dtype=rec.states.dtype))
    replayed_ys, stats, finished = jax.jit(jax.vmap(rec.replay))(perturbed)
    assert np.asarray(finished).all()
    assert np.asarray(stats["num_accepted_steps"]).tolist() == [count] * 8
    scale = wecjax.Compressible().state_scale(params)
    assert float(jnp.max(jnp.abs(replayed_ys - ys[None]) / scale)) < 1e-9


@pytest.mark.slow
def test_a_failed_member_leaves_the_ensemble_gradient_finite(params):
    """A member whose solve fails (here its step budget: 1382 steps needed, 1100 allowed) is left
    out of an ensemble objective with a zero cotangent. Its replay stops where its forward pass
    stopped, so its gradient is exactly zero, not NaN, and the ensemble's gradient (the sum of
    the members') is that of the member that finished, against a central difference. The members
    go through ``vmap`` of ``grad``, which batches the replays as the other order does; ``grad``
    of ``vmap``, the order of an ensemble objective, is test_design.py's diffrax gradient. (Both
    orders were once computed here; grad of vmap cost 40 s more of tracing and compiling in
    every suite run.)"""
    t1 = 4.0
    excs = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), sea(params, hs=1.0, t1=t1), sea(params, hs=4.25, t1=t1))

    def member(rg, e):
        p = eqx.tree_at(lambda q: q.motor.generator_damping, params, rg)
        sol = wecjax.simulate(p, e, t1=t1, save_dt=0.25, max_steps=1100)
        return jnp.where(sol.ok, jnp.mean(sol.state("X") ** 2), 0.0), sol.ok

    rg = float(params.motor.generator_damping)
    per, ok = jax.jit(jax.vmap(jax.grad(member, has_aux=True), in_axes=(None, 0)))(rg, excs)
    assert np.asarray(ok).tolist() == [True, False]
    assert float(per[1]) == 0.0
    g = float(jnp.sum(per))
    # A single central difference is at the mercy of the adaptive steps here: with a 1e-3
    # relative step it moved from -1.08e-9 to -1.27e-9 and -1.37e-9 between builds that only
    # round differently (the gradient stayed at -1.0655e-9 to 5 digits), with 3e-3 to 3e-2 it
    # gave -0.96e-9 to -1.05e-9. So the reference is the slope at rg of a least-squares
    # quadratic through 11 values of the ensemble's objective within +-2 % (-1.054e-9 in both
    # builds). The 11 x 2 solves run as one vmapped batch (one compile and one loop).
    steps = np.linspace(-0.02, 0.02, 11) * rg
    values = jax.jit(jax.vmap(lambda r: jnp.sum(jax.vmap(lambda e: member(r, e)[0])(excs))))(rg + steps)
    fd = np.polyfit(steps, np.asarray(values), 2)[1]
    assert np.isfinite(g) and abs(g) > 0
    assert g == pytest.approx(fd, rel=0.03)


@pytest.mark.slow
def test_gradient_matches_finite_differences_and_forward_mode(params):
    """jax.grad (the default ReplayAdjoint) of a sea state's objective in the machine's
    parameters and in Hs, each against a central difference, and in the bulk modulus also
    against forward mode. One compiled gradient serves every check: the sea is realized inside
    the objective, so Hs is an argument like the parameters.

    At rtol 1e-9: reverse and forward mode differentiate the same discrete solve, so they agree
    to rounding, and both are converged to the central difference. (diffrax's default checkpoint
    recomputation gave -7.6e-11 for the bulk modulus, against forward mode's -2.902e-11:
    wecjax/adjoint.py.) The bulk modulus needs the tight tolerance: at 1e-7 the discrete
    derivative of this kinked solve is only good to about 1 % in it, and where within that
    depends on rounding (-2.895e-11 against the central difference's -2.903e-11 with the
    radiation terms as matmuls, -2.949e-11 against -2.904e-11 with them as element-wise sums)."""
    t1, rtol = 4.0, 1e-9

    def objective(p, hs, adjoint=None):
        return _objective(p, wecjax.sea_excitation(jax.random.PRNGKey(0), wecjax.SeaState(hs, 9.5), p.body, t1), t1, rtol, adjoint)

    # Not jitted whole: the solve inside is (simulate's own jit), so the gradient's forward pass,
    # forward mode's and every value below take the same steps, and each is compiled once.
    grad = jax.grad(objective, argnums=(0, 1))
    value = objective
    grads, g_hs = grad(params, 4.25)
    # Relative steps where the central difference is stable to ~1e-3 against h/10 and 10 h
    # (adaptive steps make the discrete solution only piecewise smooth in the parameters); for
    # the bulk modulus a 1e-2 step is 2 % off the converged difference.
    steps = ((lambda p: p.motor.generator_damping, 1e-2), (lambda p: p.cylinder.half_length, 1e-3), (lambda p: p.oil.bulk_modulus, 1e-3))
    for where, rel_step in steps:
        g = float(where(grads))
        v = float(where(params))
        h = rel_step * v
        fd = float(value(eqx.tree_at(where, params, v + h), 4.25) - value(eqx.tree_at(where, params, v - h), 4.25)) / (2 * h)
        assert g == pytest.approx(fd, rel=5e-3, abs=0)  # abs=0: the bulk modulus's |g| is ~3e-11
        assert abs(g) > 0
    beta = jnp.asarray(params.oil.bulk_modulus)
    forward = float(jax.jacfwd(lambda b: objective(eqx.tree_at(lambda p: p.oil.bulk_modulus, params, b), 4.25, diffrax.ForwardMode()))(beta))
    assert float(grads.oil.bulk_modulus) == pytest.approx(forward, rel=1e-7, abs=0)
    fd = float(value(params, 4.25 + 2e-2) - value(params, 4.25 - 2e-2)) / 4e-2
    assert float(g_hs) == pytest.approx(fd, rel=5e-3)


def test_failure_is_reported_not_hidden(params):
    t1 = 5.0
    exc = sea(params, t1=t1)
    sol = wecjax.simulate(params, exc, t1=t1, max_steps=20)
    assert int(sol.result) == wecjax.SimulationResult.SOLVER_FAILED
    assert not np.all(np.isfinite(np.asarray(sol.ys)))
    with pytest.raises(wecjax.SimulationError, match="max_steps"):
        sol.raise_for_status()


def test_piston_reaching_the_cylinder_end_is_reported(params):
    # A storm and a machine without an end stop or generator: the piston must hit the end.
    t1 = 30.0
    p = eqx.tree_at(lambda q: (q.end_stop.d_end, q.motor.generator_damping), params, (0.0, 1.0))
    sol = wecjax.simulate(p, sea(p, hs=12.0, t1=t1), t1=t1)
    assert int(sol.result) == wecjax.SimulationResult.PISTON_AT_CYLINDER_END
    with pytest.raises(wecjax.SimulationError, match="end of the cylinder"):
        sol.raise_for_status()


@pytest.mark.parametrize(
    "where, value, match",
    [
        (lambda p: p.cylinder.volume, -0.1, "cylinder.volume"),
        (lambda p: p.end_stop.x_end, 2.5, "end_stop.x_end"),
        (lambda p: p.end_stop.x_end, 3.0, "end_stop.x_end"),
        (lambda p: p.hp.precharge_pressure, 25e6, "hp.precharge_pressure"),
        (lambda p: p.oil.bulk_modulus, float("nan"), "bulk_modulus"),
        (lambda p: p.cylinder.area_ratio, 1.5, "area_ratio"),
        (lambda p: p.valve.diameter, 0.0, "valve.diameter"),
    ],
)
def test_bad_parameters_raise_naming_the_parameter(params, where, value, match):
    bad = eqx.tree_at(where, params, value)
    with pytest.raises(wecjax.ParameterError, match=match):
        wecjax.validate(bad)
    with pytest.raises(wecjax.ParameterError, match=match):
        wecjax.simulate(bad, sea(params, t1=1.0), t1=1.0)


def test_bad_call_arguments(params):
    exc = sea(params, t1=2.0)
    with pytest.raises(ValueError, match="t1"):
        wecjax.simulate(params, exc, t1=-1.0)
    with pytest.raises(ValueError, match="y0"):
        wecjax.simulate(params, exc, t1=1.0, y0=jnp.zeros(3))
    with pytest.raises(TypeError, match="model"):
        wecjax.simulate(params, exc, t1=1.0, model="compressible")
    with pytest.raises(Exception, match="excitation"):
        wecjax.simulate(params, exc, t1=5.0)  # beyond the excitation's end
