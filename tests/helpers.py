"""Test helpers: deterministic excitations and small runs, a root finder's decision, and the
reverse-mode replay's recording solve taken apart."""

import importlib
from typing import Callable, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

import wecjax
from wecjax.waves import ExcitationHistory, WaveComponents, excitation_history


def sea(params, hs=4.25, tp=9.5, t1=20.0, seed=0):
    return wecjax.sea_excitation(jax.random.PRNGKey(seed), wecjax.SeaState(hs=hs, tp=tp), params.body, t1)


def regular(params, omega, t1, amplitude=1.0):
    """Excitation of a regular wave of ``amplitude`` [m] at ``omega`` [rad/s]."""
    w = WaveComponents(omega=jnp.array([omega]), amplitude=jnp.array([amplitude]), phase=jnp.zeros(1))
    return excitation_history(w, params.body.excitation_omega, params.body.excitation_gain, t1)


def calm(t1, dt=0.1):
    """No waves."""
    n = int(round(t1 / dt)) + 1
    return ExcitationHistory(t0=jnp.asarray(0.0), dt=jnp.asarray(dt), force=jnp.zeros(n), rate=jnp.zeros(n))


def chord_decision(finder, step, size, prev):
    """What an optimistix root finder decides on an iteration state (iteration, scaled size of
    the last update, of the one before): "stop" (successfully), "go on" or "fail". optimistix
    iterates while the finder neither says stop nor reports a failure."""
    import optimistix as optx

    fn = lambda y, args: (y - 1.0, None)  # noqa: E731
    y = jnp.zeros(2)
    state = finder.init(fn, y, None, {}, jax.ShapeDtypeStruct((2,), jnp.float64), None, frozenset())
    state = eqx.tree_at(lambda s: (s.step, s.diffsize, s.diffsize_prev), state,
                        (jnp.asarray(step), jnp.asarray(size), jnp.asarray(prev)))
    stop, result = finder.terminate(fn, y, None, {}, state, frozenset())
    return ("stop" if bool(stop) else "go on") if result == optx.RESULTS.successful else "fail"


class Recorded(NamedTuple):
    """A recording solve of wecjax.simulate's ReplayAdjoint: what it saved, its stats, the
    accepted steps' times and states that the gradient's replay follows, whether it finished, and
    ``replay(states) -> (ys, stats, finished)``, the replay along those steps from ``states`` (the
    recorded ones or perturbed ones; jit or vmap it)."""

    ys: object
    stats: dict
    step_ts: object
    states: object
    ok: object
    replay: Callable


def recorded_solve(params, exc, ts, *, tol, solver, max_steps) -> Recorded:
    """The compressible model's solve as the forward pass of the default gradient runs it (private
    API: ``wecjax.simulate._diffeqsolve`` with the record on, then ``wecjax.adjoint._Replay``),
    saving at ``ts``, with rtol = atol = ``tol`` and simulate's PID coefficients."""
    from wecjax import adjoint
    from wecjax.params import traced_floats

    simulate_module = importlib.import_module("wecjax.simulate")  # the package's name is the function
    model = wecjax.Compressible()
    controller = diffrax.PIDController(rtol=tol, atol=tol, pcoeff=0.2, icoeff=0.4)
    diff = (traced_floats(params), exc, model.initial_state(params))
    solve = eqx.Partial(simulate_module._diffeqsolve, model=model, solver=solver, max_steps=max_steps, check_end=True)
    (ys, _, stats), (step_ts, states), ok = jax.jit(
        lambda d: solve(d, (ts,), controller, diffrax.RecursiveCheckpointAdjoint(), True))(diff)
    follow = adjoint._Replay(step_ts, ts[-1], tol, tol, controller.norm)

    def replay(recorded):
        (replayed, _, replay_stats), _, finished = solve(diff, (ts,), follow, diffrax.RecursiveCheckpointAdjoint(), False, recorded)
        return replayed, replay_stats, finished

    return Recorded(ys, stats, step_ts, states, ok, replay)
