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
def test_gradient_matches_finite_differences_and_forward_mode_and_a_failed_member_gives_zero(params):
    """jax.grad (the default ReplayAdjoint) of one sea state's objective, under vmap over two
    members: the reference machine, and one with three times its bulk modulus, whose solve
    exhausts its step budget (about 5,900 steps needed at this tolerance, 5,000 allowed,
    against about 4,200 for the first). One compiled gradient serves every check, the sea
    realized inside the objective so that Hs is an argument like the parameters.

    - The failed member is left out with a zero cotangent. Its replay stops where its forward
      pass stopped, so its gradient is exactly zero in every parameter and in Hs, not NaN.
    - The finished member's gradient in three parameters and in Hs is each against a central
      difference, computed by the same program on pairs of perturbed members.
    - In the bulk modulus it is also against forward mode (diffrax.ForwardMode under the same
      vmap): both differentiate the same discrete solve, so they agree to rounding.

    At rtol 1e-9 the solve is converged enough for central differences of this kinked solve.
    In a 4 s solve, diffrax's default checkpoint recomputation gave -7.6e-11 for the bulk
    modulus, against forward mode's -2.902e-11 (wecjax/adjoint.py). ``grad`` of ``vmap``, the order of an
    ensemble objective, is test_design.py's diffrax gradient."""
    t1, rtol = 2.0, 1e-9

    def member(p, hs, adjoint=None):
        exc = wecjax.sea_excitation(jax.random.PRNGKey(0), wecjax.SeaState(hs, 9.5), p.body, t1)
        sol = wecjax.simulate(p, exc, t1=t1, save_dt=0.25, rtol=rtol, atol=rtol, max_steps=5_000, adjoint=adjoint)
        value = jnp.mean(sol.state("X") ** 2) + 1e-14 * jnp.mean(sol.state("P_A") ** 2)
        return jnp.where(sol.ok, value, 0.0), sol.ok

    stack = lambda *trees: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)  # noqa: E731
    beta = lambda p: p.oil.bulk_modulus  # noqa: E731
    stiff = eqx.tree_at(beta, params, 3 * beta(params))
    both = jax.jit(jax.vmap(jax.value_and_grad(member, argnums=(0, 1), has_aux=True)))
    hs = jnp.asarray([4.25, 4.25])
    (_, ok), (grads, g_hs) = both(stack(params, stiff), hs)
    assert np.asarray(ok).tolist() == [True, False]
    assert float(g_hs[1]) == 0.0
    assert all(np.all(np.asarray(leaf[1]) == 0.0) for leaf in jax.tree_util.tree_leaves(grads))

    def central(up, down, hs_up=4.25, hs_down=4.25):
        (values, ok), _ = both(stack(up, down), jnp.asarray([hs_up, hs_down]))
        assert np.asarray(ok).all()
        return float(values[0] - values[1])

    # Relative steps where the central difference was stable to ~1e-3 against h/10 and 10 h in a 4 s solve
    # (adaptive steps make the discrete solution only piecewise smooth in the parameters); for
    # the bulk modulus a 1e-2 step is 2 % off the converged difference. The discrete derivative
    # in the bulk modulus, across the valves' kinks, is good to about 1 % even here, and where
    # within that depends on rounding: in a 4 s solve this batched program gave -2.876e-11,
    # the same solve unbatched -2.902e-11, against the central difference's -2.903e-11.
    steps = ((lambda p: p.motor.generator_damping, 1e-2, 5e-3), (lambda p: p.cylinder.half_length, 1e-3, 5e-3), (beta, 1e-3, 2e-2))
    for where, rel_step, rel in steps:
        g = float(where(grads)[0])
        v = float(where(params))
        h = rel_step * v
        fd = central(eqx.tree_at(where, params, v + h), eqx.tree_at(where, params, v - h)) / (2 * h)
        assert g == pytest.approx(fd, rel=rel, abs=0)  # abs=0: the bulk modulus's |g| is ~3e-11
        assert abs(g) > 0
    assert float(g_hs[0]) == pytest.approx(central(params, params, 4.25 + 2e-2, 4.25 - 2e-2) / 4e-2, rel=5e-3)

    def along_beta(p, b, hs):
        return member(eqx.tree_at(beta, p, b), hs, diffrax.ForwardMode())[0]

    forward = jax.jit(jax.vmap(jax.jacfwd(along_beta, argnums=1)))(stack(params, stiff), jnp.stack([beta(params), beta(stiff)]), hs)
    assert float(beta(grads)[0]) == pytest.approx(float(forward[0]), rel=1e-7, abs=0)
    assert float(forward[1]) == 0.0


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
