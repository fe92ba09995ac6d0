"""Design parameters, the differentiable wear objective, and the optax loop."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from wecjax import design as dz
from wecjax import montecarlo
from wecjax.fused import Batching, FusedSolver, Newton, Reverse

K3 = FusedSolver(method="kvaerno3", batching=Batching(max_lanes=None, steps_per_write=0))


@pytest.fixture(scope="module")
def setup(params):
    st = montecarlo.StreamSettings(duration=20.0, t_start=5.0, chunk=10.0, soft_width=0.05, rtol=1e-7, atol=1e-7)
    obj = dz.WearObjective(
        sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=np.linspace(-1.5, 1.5, 31), settings=st, penalty=dz.Penalty(power_target=1e5)
    )
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    return params, obj, keys


def test_design_round_trip_and_bounds(params):
    d = dz.Design.of(params)
    values = d.physical()
    assert float(values["cylinder.half_length"]) == pytest.approx(2.5)
    assert float(values["motor.generator_damping"]) == pytest.approx(20.0)
    # Any coordinates give a valid machine: the reparameterisation cannot leave the bounds.
    for u in (-30.0, 0.0, 30.0):
        extreme = dz.Design(u={k: jnp.asarray(u) for k in d.u})
        p = dz.to_params(extreme, params)
        wecjax.validate(p)
        for name, (lo, hi, _) in dz.DESIGN_BOUNDS.items():
            assert lo <= float(extreme.physical()[name]) <= hi
    with pytest.raises(ValueError, match="outside its bounds"):
        dz.Design.from_physical({**{k: float(v) for k, v in values.items()}, "cylinder.volume": 1.0})


# The tests that share the module's gradient fixtures run on one pytest-xdist worker
# (pyproject.toml's --dist loadgroup): spread over both, each worker computed the 64-90 s
# reverse-mode fixture again (and the fused reverse-mode one).
_SHARED_GRADIENTS = pytest.mark.xdist_group("design_gradients")


@pytest.fixture(scope="module")
def reverse_gradient(setup):
    """Reverse mode through the diffrax solves (``value_and_grad``'s default)."""
    params, obj, keys = setup
    return eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, params))(dz.Design.of(params))


@pytest.mark.slow
@_SHARED_GRADIENTS
def test_objective_gradient_matches_finite_differences_for_every_parameter(setup, reverse_gradient):
    params, obj, keys = setup
    d = dz.Design.of(params)
    f = eqx.filter_jit(lambda d: dz.evaluate(d, keys, obj, params)[0])
    _, g = reverse_gradient
    h = 1e-3
    for name in dz.DESIGN_BOUNDS:
        up = eqx.tree_at(lambda q: q.u[name], d, d.u[name] + h)
        down = eqx.tree_at(lambda q: q.u[name], d, d.u[name] - h)
        fd = (float(f(up)) - float(f(down))) / (2 * h)
        assert float(g.u[name]) == pytest.approx(fd, rel=0.03, abs=1e-4), name


def _plain(design):
    """The design as ``dz.optimise`` passes it to its step (float64 arrays, not weakly typed), so
    that the fixture below and test_optimise_runs_and_records_history trace the same program and
    the second loads it from the compilation cache."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a, np.float64)), design)


@pytest.fixture(scope="module")
def fused_forward_gradient(setup):
    params, obj, keys = setup
    return eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, params, solver=K3))(_plain(dz.Design.of(params)))


@pytest.mark.slow
@_SHARED_GRADIENTS
def test_forward_mode_gradient_through_the_fused_solver_matches_reverse_mode(setup, reverse_gradient, fused_forward_gradient):
    # Two independent routes to dJ/du: forward mode through the fused ensemble solver against
    # reverse mode through the diffrax solves (itself checked against finite differences above).
    params, obj, keys = setup
    (j_ref, _), g_ref = reverse_gradient
    (j, aux), g = fused_forward_gradient
    assert int(aux["failed"]) == 0
    assert float(j) == pytest.approx(float(j_ref), rel=1e-5)
    assert set(g.u) == set(dz.DESIGN_BOUNDS)
    for name in dz.DESIGN_BOUNDS:
        assert float(g.u[name]) == pytest.approx(float(g_ref.u[name]), rel=0.01, abs=1e-4), name


@pytest.fixture(scope="module")
def fused_reverse_gradient(setup):
    params, obj, keys = setup
    solver = dataclasses.replace(K3, differentiation=Reverse())
    return eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, params, solver=solver))(dz.Design.of(params))


@pytest.mark.slow
@_SHARED_GRADIENTS
def test_reverse_mode_through_the_fused_solver_matches_both_other_routes(reverse_gradient, fused_forward_gradient, fused_reverse_gradient):
    # The fused solver's discrete adjoint against reverse mode through the diffrax solves (as
    # forward mode is checked above), and against forward mode through the fused solver. The
    # two fused routes differentiate the same discrete map (tests/test_fused.py checks them
    # equal to rounding on one step sequence), but each is compiled into its own program, whose
    # rounding sends the adaptive steps along another sequence (J differs by ~1e-9 here); on
    # this case that moves the gradient by ~1e-3 of its largest component.
    (j, aux), g = fused_reverse_gradient
    (j_ref, _), g_ref = reverse_gradient
    (j_fwd, _), g_fwd = fused_forward_gradient
    assert int(aux["failed"]) == 0
    assert float(j) == pytest.approx(float(j_fwd), rel=1e-7)
    largest = max(abs(float(v)) for v in g_fwd.u.values())
    for name in dz.DESIGN_BOUNDS:
        assert float(g.u[name]) == pytest.approx(float(g_ref.u[name]), rel=0.01, abs=1e-4), name
        assert abs(float(g.u[name]) - float(g_fwd.u[name])) < 5e-3 * largest, name


@pytest.mark.slow
@_SHARED_GRADIENTS
def test_optimise_runs_and_records_history(setup, fused_forward_gradient):
    params, obj, keys = setup
    # The fused solver's forward mode, as `wecjax optimise` uses it (the diffrax reverse-mode
    # gradient is checked by the tests above). Its step is the fused_forward_gradient fixture's
    # program, so its first objective is the fixture's J to the last digit.
    best, history = dz.optimise(params, obj, keys, iterations=2, learning_rate=0.05, solver=K3)
    assert history[0]["objective"] == float(fused_forward_gradient[0][0])
    assert [h["iteration"] for h in history] == [0, 1, 2]
    assert all(np.isfinite(h["objective"]) for h in history)
    assert history[0]["design"]["cylinder.half_length"] == pytest.approx(2.5)
    wecjax.validate(dz.to_params(best, params))
    # The best design is the lowest objective among the feasible iterates (power >= target).
    feasible = [h for h in history if h["feasible"] and h["failed"] == 0]
    assert all(h["feasible"] == (h["mean_power"] >= obj.penalty.power_target) for h in history)
    chosen = min(feasible or history, key=lambda h: h["objective"])
    for name, value in best.physical().items():
        assert float(value) == pytest.approx(chosen["design"][name], rel=1e-12)


@pytest.mark.slow
def test_optimise_refuses_the_nan_gradient_of_an_overflowing_record(params):
    # A record too small for the accepted steps gives a NaN gradient of a finite objective;
    # optimise must stop and name the setting rather than let Adam walk into NaN designs.
    st = montecarlo.StreamSettings(duration=4.0, t_start=1.0, chunk=2.0, soft_width=0.05)
    obj = dz.WearObjective(
        sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=np.linspace(-1.0, 1.0, 5), settings=st, penalty=dz.Penalty(power_target=1e5)
    )
    solver = dataclasses.replace(K3, newton=Newton(valves=None), differentiation=Reverse(record_per_sample=0.01, record_extra=0))
    with pytest.raises(ValueError, match="Reverse.record_per_sample"):
        dz.optimise(params, obj, jax.random.split(jax.random.PRNGKey(0), 1), iterations=1, start=dz.Design.of(params, ["cylinder.volume"]), solver=solver)


def test_subset_design_with_constant_force_matches_cylinder_variant(params):
    from wecjax.config import cylinder_variant

    d = dz.Design.from_physical({"cylinder.half_length": 2.0, "cylinder.volume": 0.12}, keep="force")
    got = dz.to_params(d, params)
    want = cylinder_variant(2.0, 0.12, keep="force")
    for path in (
        "cylinder.half_length",
        "cylinder.volume",
        "end_stop.x_end",
        "motor.generator_damping",
        "hp.precharge_pressure",
        "hp.initial_pressure",
        "valve.diameter",
    ):
        g, w = got, want
        for part in path.split("."):
            g, w = getattr(g, part), getattr(w, part)
        assert float(g) == pytest.approx(float(w), rel=1e-12), path
    # Only the named parameters are free; the cylinder sets the generator under keep="force".
    assert set(d.u) == {"cylinder.half_length", "cylinder.volume"}
    with pytest.raises(ValueError, match="cylinder sets"):
        dz.Design.of(params, ["cylinder.half_length", "motor.generator_damping"], keep="force")
    with pytest.raises(ValueError, match="unknown design parameter"):
        dz.Design.from_physical({"bore": 0.2})


@pytest.mark.slow
def test_several_sea_states_weight_linearly(params):
    # J over sea states is the weighted sum of the objectives at each sea state alone, and so is
    # its gradient (linearity of the expectation; each sea state has its own smooth maximum). The
    # objective at one sea state alone is this one with both sea states set to it (the same
    # realizations and weights summing to 1), so one compiled program gives all three: Hs and Tp
    # are arrays, traced. A smooth maximum taken over the weighted profiles instead would pass
    # the one-sea-state calls and fail the mixed one.
    st = montecarlo.StreamSettings(duration=12.0, t_start=4.0, chunk=6.0, soft_width=0.05)
    seas = tuple(wecjax.SeaState(jnp.asarray(hs), jnp.asarray(tp)) for hs, tp in ((4.25, 9.5), (2.0, 7.0)))
    common = dict(weights=(0.3, 0.7), levels=np.linspace(-1.0, 1.0, 11), settings=st, penalty=dz.Penalty(power_target=1e5))
    keys = jax.random.split(jax.random.PRNGKey(3), 1)
    d = dz.Design.of(params, ["motor.generator_damping", "cylinder.volume"])
    # Forward mode through the fused solver (the CLI's route), the cheapest to compile here.
    solver = dataclasses.replace(K3, newton=Newton(valves=None))
    value_and_grad = eqx.filter_jit(lambda d, obj: dz.value_and_grad(d, keys, obj, params, solver=solver))

    def vg(*states):
        (j, _), g = value_and_grad(d, dz.WearObjective(sea_states=states, **common))
        return j, g

    j, g = vg(*seas)
    parts = [vg(s, s) for s in seas]
    assert float(j) == pytest.approx(0.3 * float(parts[0][0]) + 0.7 * float(parts[1][0]), rel=1e-9)
    for name in d.u:
        assert float(g.u[name]) == pytest.approx(0.3 * float(parts[0][1].u[name]) + 0.7 * float(parts[1][1].u[name]), rel=1e-6)
    # The two sea states differ, so the check is not trivially 0.3 x + 0.7 x.
    assert float(parts[0][0]) != pytest.approx(float(parts[1][0]), rel=0.05)
    with pytest.raises(ValueError, match="one weight per sea state"):
        dz.WearObjective(sea_states=seas, **{**common, "weights": (1.0,)})


@pytest.mark.slow
@_SHARED_GRADIENTS
def test_fused_gradient_on_two_devices_matches_one_device(setup, fused_reverse_gradient):
    # In a fresh process with 2 JAX CPU devices, value_and_grad with the fused solver in reverse
    # mode (wecjax optimise --gradient reverse) splits the realizations over the devices (the discrete
    # adjoint through a shard_map); J and dJ/du must match the one-device values of this
    # process to the solver's rounding noise.
    import json
    import subprocess
    import sys

    params, obj, keys = setup
    (j, _), g = fused_reverse_gradient
    assert obj.settings.duration == 20.0 and keys.shape == (2, 2)  # as rebuilt in the child
    child = """
import jax
jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_enable_x64", True)
import json
import numpy as np
import wecjax
from wecjax import design as dz, montecarlo
import dataclasses
from wecjax.fused import Batching, FusedSolver, Reverse
K3 = FusedSolver(method="kvaerno3", batching=Batching(max_lanes=None, steps_per_write=0))
# the setup fixture's objective and keys:
st = montecarlo.StreamSettings(duration=20.0, t_start=5.0, chunk=10.0, soft_width=0.05, rtol=1e-7, atol=1e-7)
obj = dz.WearObjective(sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=np.linspace(-1.5, 1.5, 31),
                       settings=st, penalty=dz.Penalty(power_target=1e5))
keys = jax.random.split(jax.random.PRNGKey(0), 2)
params = wecjax.reference_config()
# The design as an optimiser's step leaves it: replicated over the devices, the mesh in its
# arrays' types (reverse mode through the shard_map once failed on such inputs).
mesh = jax.make_mesh((2,), ("realization",), axis_types=(jax.sharding.AxisType.Auto,))
d = jax.device_put(dz.Design.of(params), jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
(j, aux), g = dz.value_and_grad(d, keys, obj, params, solver=dataclasses.replace(K3, differentiation=Reverse()))
print(json.dumps({"devices": jax.local_device_count(), "j": float(j), "g": {k: float(v) for k, v in g.u.items()}}))
"""
    out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    two = json.loads(out.stdout.strip().splitlines()[-1])
    assert two["devices"] == 2
    assert two["j"] == pytest.approx(float(j), rel=1e-6)
    largest = max(abs(float(v)) for v in g.u.values())
    for name, value in g.u.items():
        assert two["g"][name] == pytest.approx(float(value), abs=2e-3 * largest), name
