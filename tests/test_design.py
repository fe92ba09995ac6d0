"""Design parameters, the differentiable wear objective, and the optax loop."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from wecjax import design as dz
from wecjax import montecarlo


@pytest.fixture(scope="module")
def setup(params):
    st = montecarlo.StreamSettings(duration=20.0, t_start=5.0, chunk=10.0, soft_width=0.05, rtol=1e-7, atol=1e-7)
    obj = dz.WearObjective(sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=np.linspace(-1.5, 1.5, 31),
                           settings=st, power_target=1e5)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    return params, obj, keys


def test_design_round_trip_and_bounds(params):
    d = dz.Design.of(params)
    values = d.physical()
    assert float(values["half_length"]) == pytest.approx(2.5)
    assert float(values["generator_damping"]) == pytest.approx(20.0)
    # Any coordinates give a valid machine: the reparameterisation cannot leave the bounds.
    for u in (-30.0, 0.0, 30.0):
        extreme = dz.Design(u={k: jnp.asarray(u) for k in d.u})
        p = dz.to_params(extreme, params)
        wecjax.validate(p)
        for name, (lo, hi, _, _) in dz.DESIGN_BOUNDS.items():
            assert lo <= float(extreme.physical()[name]) <= hi
    with pytest.raises(ValueError, match="outside its bounds"):
        dz.Design.from_physical({**{k: float(v) for k, v in values.items()}, "volume": 1.0})


def test_objective_gradient_matches_finite_differences_for_every_parameter(setup):
    params, obj, keys = setup
    d = dz.Design.of(params)
    f = eqx.filter_jit(lambda d: dz.evaluate(d, keys, obj, params)[0])
    g = eqx.filter_jit(eqx.filter_grad(lambda d: dz.evaluate(d, keys, obj, params)[0]))(d)
    h = 1e-3
    for name in dz.DESIGN_BOUNDS:
        up = eqx.tree_at(lambda q: q.u[name], d, d.u[name] + h)
        down = eqx.tree_at(lambda q: q.u[name], d, d.u[name] - h)
        fd = (float(f(up)) - float(f(down))) / (2 * h)
        assert float(g.u[name]) == pytest.approx(fd, rel=0.03, abs=1e-4), name


def test_vmap_of_grad_over_realizations(setup):
    params, obj, keys = setup
    d = dz.Design.of(params)
    per = jax.vmap(lambda k: eqx.filter_grad(lambda d: dz.evaluate(d, k[None], obj, params)[0])(d))(keys)
    assert per.u["half_length"].shape == (2,)
    one = eqx.filter_grad(lambda d: dz.evaluate(d, keys[1:], obj, params)[0])(d)
    # Agreement to the gradient's own accuracy (~1-3 % against finite differences): batched
    # linear algebra rounds differently and moves adaptive steps relative to the valve kinks.
    assert float(per.u["volume"][1]) == pytest.approx(float(one.u["volume"]), rel=0.05)
    assert float(per.u["volume"][0]) != pytest.approx(float(per.u["volume"][1]), rel=0.05)


def test_optimise_runs_and_records_history(setup):
    params, obj, keys = setup
    best, history = dz.optimise(params, obj, keys[:1], iterations=2, learning_rate=0.05)
    assert [h["iteration"] for h in history] == [0, 1, 2]
    assert all(np.isfinite(h["objective"]) for h in history)
    assert history[0]["design"]["half_length"] == pytest.approx(2.5)
    wecjax.validate(dz.to_params(best, params))
