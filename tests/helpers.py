"""Test helpers: deterministic excitations and small runs, and a root finder's decision."""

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
