"""Physics of the assembled models against closed forms, conservation laws, limits and scipy."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate

import wecjax
from wecjax import pto
from helpers import calm, exact_stick_slip, regular, sea


class _CompressibleWithStorage(wecjax.Compressible):
    """Compressible model plus one state s with ds/dt = (V_A dP_A/dt + V_B dP_B/dt) / beta:
    the oil held by compression. V_A + V_B + Q_HP + Q_LP + s must then be exactly constant."""

    def state_names(self, params):
        return (*super().state_names(params), "s")

    def rhs(self, t, y, args):
        params, _ = args
        dy = super().rhs(t, y[:-1], args)
        names = super().state_names(params)
        cyl = params.cylinder
        ap, L, a = cyl.piston_area, cyl.half_length, cyl.area_ratio
        x = y[0]
        va, vb = ap * (L - x), a * ap * (L + x)  # by hand, not from pto
        ds = (va * dy[names.index("P_A")] + vb * dy[names.index("P_B")]) / params.oil.bulk_modulus
        return jnp.append(dy, ds)

    def initial_state(self, params):
        return jnp.append(super().initial_state(params), 0.0)

    def state_scale(self, params):
        return jnp.append(super().state_scale(params), 1e-3)


def test_oil_volume_is_conserved(params):
    t1 = 20.0
    exc = sea(params, t1=t1)
    model = _CompressibleWithStorage()
    sol = wecjax.simulate(params, exc, t1=t1, model=model, save_dt=0.1).raise_for_status()
    names = model.state_names(params)
    ys = np.asarray(sol.ys)
    cyl = params.cylinder
    ap, L, a = float(cyl.piston_area), float(cyl.half_length), float(cyl.area_ratio)
    x = ys[:, 0]
    total = ap * (L - x) + a * ap * (L + x) + ys[:, names.index("Q_HP")] + ys[:, names.index("Q_LP")] + ys[:, -1]
    pumped = np.sum(np.abs(np.diff(ys[:, names.index("Q_HP")])))
    assert pumped > 0.05  # the valves did open: this is not a trivial check
    assert np.max(np.abs(total - total[0])) < 1e-6 * pumped
    # The compression term matters: without it the geometric volume drifts far more.
    geometric = total - ys[:, -1]
    assert np.max(np.abs(geometric - geometric[0])) > 100 * np.max(np.abs(total - total[0]))


@pytest.mark.slow
def test_incompressible_oil_volume_is_exactly_conserved(params):
    t1 = 20.0
    exc = sea(params, t1=t1)
    model = wecjax.Incompressible()
    sol = wecjax.simulate(params, exc, t1=t1, model=model, save_dt=0.1).raise_for_status()
    obs = jax.vmap(lambda t, y: model.observables(t, y, params, exc))(sol.ts, sol.ys)
    vol = np.asarray(obs["oil_volume"])
    assert np.max(np.abs(vol - vol[0])) < 1e-9


def test_hfo_frequency_in_a_blocked_period(params):
    # Calm sea, valves closed (L P < P_A, P_B < HP with F_m = 0 at X = 0), a small kick: the buoy
    # rings on the oil spring at omega_n(X) = sqrt((K_fluid + S)/(m + A_inf)) (paper eq. 27).
    model = wecjax.Compressible()
    t1 = 12.0
    y0 = model.initial_state(params)
    names = model.state_names(params)
    p_a = 8e6
    y0 = y0.at[names.index("V")].set(0.05).at[names.index("P_A")].set(p_a).at[names.index("P_B")].set(p_a / 0.75)
    sol = wecjax.simulate(params, calm(t1), t1=t1, model=model, y0=y0, save_dt=0.002).raise_for_status()
    ts, x, v = np.asarray(sol.ts), np.asarray(sol.state("X")), np.asarray(sol.state("V"))
    pa, pb = np.asarray(sol.state("P_A")), np.asarray(sol.state("P_B"))
    assert pa.min() > 1e6 and pb.max() < 17e6  # valves never opened
    up = np.flatnonzero((v[:-1] < 0) & (v[1:] >= 0))
    t_up = ts[up] - v[up] * (ts[up + 1] - ts[up]) / (v[up + 1] - v[up])
    measured = 2 * np.pi / np.mean(np.diff(t_up))
    body = params.body
    expected = float(pto.natural_frequency(x.mean(), params.cylinder, params.oil.bulk_modulus, body.mass + body.added_mass_inf, body.hydrostatic_stiffness))
    assert measured == pytest.approx(expected, rel=0.01)
    assert 6.5 < expected < 7.5  # omega_min = 7.10 rad/s for beta = 1.4e9 (6.04 in Table 1, beta = 1e9)


@pytest.mark.parametrize("ka", [0.4, 1.0])
def test_linear_limit_matches_frequency_domain(params, hydro, ka):
    omega = float(np.sqrt(ka * 9.81 / 5.0))  # a table frequency: no interpolation of A, B
    i = int(np.argmin(np.abs(hydro.omega - omega)))
    damping = 3e5
    # Hulme's own A_inf, so time and frequency domains describe the same body.
    p = eqx.tree_at(lambda q: q.body.added_mass_inf, params, hydro.added_mass_inf)
    t1 = 240.0
    model = wecjax.LinearDamper(damping=damping)
    sol = wecjax.simulate(p, regular(p, omega, t1), t1=t1, model=model, save_dt=0.02).raise_for_status()
    ts, x = np.asarray(sol.ts), np.asarray(sol.state("X"))
    late = ts > t1 - 4 * 2 * np.pi / omega
    amp_td = 0.5 * (x[late].max() - x[late].min())
    m = float(p.body.mass)
    s = float(p.body.hydrostatic_stiffness)
    h = -(omega**2) * (m + hydro.added_mass[i]) + 1j * omega * (hydro.damping[i] + damping) + s
    amp_fd = hydro.excitation[i] / abs(h)
    assert amp_td == pytest.approx(amp_fd, rel=0.01)


@pytest.mark.slow
def test_diffrax_matches_scipy_radau(params):
    t1 = 8.0
    exc = sea(params, t1=t1)
    model = wecjax.Compressible()
    sol = wecjax.simulate(params, exc, t1=t1, model=model, save_dt=0.1, rtol=1e-9, atol=1e-9, max_steps=200_000).raise_for_status()
    scale = model.state_scale(params)
    f = jax.jit(lambda t, u: model.rhs(t, u * scale, (params, exc)) / scale)
    jac = jax.jit(jax.jacfwd(lambda t, u: model.rhs(t, u * scale, (params, exc)) / scale, argnums=1))
    ref = scipy.integrate.solve_ivp(
        lambda t, u: np.asarray(f(t, u)),
        (0.0, t1),
        np.asarray(model.initial_state(params) / scale),
        method="Radau",
        t_eval=np.asarray(sol.ts),
        rtol=1e-10,
        atol=1e-10,
        jac=lambda t, u: np.asarray(jac(t, u)),
    )
    assert ref.success
    ys_ref = ref.y.T * np.asarray(scale)
    ys = np.asarray(sol.ys)
    names = model.state_names(params)
    assert np.max(np.abs(ys[:, 0] - ys_ref[:, 0])) < 1e-5  # X [m]
    assert np.max(np.abs(ys[:, names.index("P_A")] - ys_ref[:, names.index("P_A")])) < 1e3  # [Pa] of ~1e7
    assert np.max(np.abs(ys[:, 0])) > 0.3  # it moved


@pytest.mark.slow
def test_incompressible_matches_an_exact_event_driven_stick_slip_solution(params):
    """Incompressible against an independent exact switched solution (tests/helpers.py: numpy,
    scipy DOP853, stick and release located as events) on the same sea: its regularised stick
    may move X by at most stick_velocity * stick_time = 1e-6 m per stop, and outside the stick
    band its velocity is the exact one (a model that, inside the band, slid with the resistance
    of the direction the force pushes was 0.75 mm and 2.2 mm/s off over 200 s)."""
    t1 = 60.0
    exc = sea(params, t1=t1)
    model = wecjax.Incompressible()
    sol = wecjax.simulate(params, exc, t1=t1, model=model, save_dt=0.01, rtol=1e-9, atol=1e-9, max_steps=400_000).raise_for_status()
    ys = np.asarray(sol.ys)
    ref = exact_stick_slip(params, exc, t1, np.asarray(sol.ts))
    stops = np.sum((ref[1:, 1] == 0) & (ref[:-1, 1] != 0))
    assert stops >= 8 and np.max(np.abs(ref[:, 0])) > 1.0  # it stuck and slid, many times
    assert np.max(np.abs(ys[:, 0] - ref[:, 0])) < 2e-6 * stops
    sliding = (np.abs(ys[:, 1]) > model.stick_velocity) & (np.abs(ref[:, 1]) > model.stick_velocity)
    assert np.max(np.abs(ys[sliding, 1] - ref[sliding, 1])) < 1e-4
    # Every sample the exact solution holds still, the model is stuck or within the band.
    assert np.all(np.abs(ys[ref[:, 1] == 0, 1]) < model.stick_velocity)


@pytest.mark.slow
def test_incompressible_is_the_infinite_bulk_modulus_limit(params):
    t1 = 40.0
    exc = sea(params, t1=t1)
    ref = wecjax.simulate(params, exc, t1=t1, model=wecjax.Incompressible(), save_dt=0.05).raise_for_status()
    x_ref = np.asarray(ref.state("X"))
    errors = []
    for beta in (1e9, 1e10, 1e11):
        p = eqx.tree_at(lambda q: q.oil.bulk_modulus, params, beta)
        sol = wecjax.simulate(p, exc, t1=t1, save_dt=0.05, max_steps=400_000).raise_for_status()
        errors.append(np.max(np.abs(np.asarray(sol.state("X")) - x_ref)))
    # Converges like beta^(-1/2) (measured: 0.22, 0.066, 0.020 m): each decade cuts the
    # error by more than 2x, and at 1e11 Pa it is a few cm against motions of ~2 m.
    assert errors[1] < 0.45 * errors[0]
    assert errors[2] < 0.45 * errors[1]
    assert errors[2] < 0.03


def test_linear_block_is_that_of_the_jacobian():
    """Compressible.linear_block (the radiation states) against forward-mode AD of the whole rhs,
    at states with valves open and shut, the buoy off centre, radiation states non-zero and three
    times: the declared columns are the Jacobian's, the block's rows meet the other states only
    in V's column and its columns meet them only in dV/dt's row. Incompressible declares none
    (its buoy force depends on z only while the buoy slides)."""
    from wecjax.model import Compressible

    params = wecjax.reference_config()
    model = Compressible()
    names = model.state_names(params)
    exc = wecjax.sea_excitation(jax.random.PRNGKey(0), wecjax.SeaState(4.25, 9.5), params.body, 20.0)
    block = model.linear_block(params)
    r = list(block.indices)
    c = [j for j in range(len(names)) if j not in r]
    assert [names[j] for j in r] == [f"z{i + 1}" for i in range(len(r))] and block.columns.shape == (len(names), len(r))
    assert names[block.input] == "V" and names[block.output] == "V"
    rng = np.random.default_rng(1)
    p_hp, p_lp = float(params.hp.initial_pressure), float(params.lp.initial_pressure)
    for t, (p_a, p_b) in zip((1.0, 7.3, 12.0), ((p_hp + 3e4, p_lp - 2e3), (p_lp - 5e3, p_hp + 1e5), (0.5 * (p_hp + p_lp),) * 2)):
        y = model.initial_state(params).at[0].set(rng.uniform(-1, 1)).at[1].set(rng.uniform(-1, 1))
        y = y.at[jnp.asarray(r)].set(jnp.asarray(rng.normal(size=len(r))))
        y = y.at[names.index("P_A")].set(p_a).at[names.index("P_B")].set(p_b)
        full = np.asarray(jax.jacfwd(lambda yy: model.rhs(t, yy, (params, exc)))(y))
        np.testing.assert_allclose(np.asarray(block.columns), full[:, r], rtol=1e-13, atol=0)
        assert np.all(full[np.ix_(r, [j for j in c if j != block.input])] == 0)
        assert np.all(full[np.ix_([i for i in c if i != block.output], r)] == 0)
        assert np.any(full[r, block.input] != 0) and np.any(full[block.output, r] != 0)
    assert wecjax.Incompressible().jacobian_structure(params) == wecjax.fused.Structure()


def test_low_rank_jacobian_is_the_valve_part_of_the_jacobian():
    """Compressible.low_rank_jacobian's a diag(kappa) b^T against forward-mode AD of the whole
    rhs minus the same with every valve shut (valve_flow = 0): equal in every column but X's,
    where the flows also enter through d(beta/V)/dX, with valves A1 + B2 open, A2 + B1 open,
    and all shut; and low_rank_switches' slopes and pressure drops."""
    from unittest import mock

    from wecjax.model import Compressible

    params = wecjax.reference_config()
    model = Compressible()
    names = model.state_names(params)
    exc = wecjax.sea_excitation(jax.random.PRNGKey(0), wecjax.SeaState(4.25, 9.5), params.body, 20.0)
    base = model.initial_state(params).at[0].set(0.3).at[1].set(0.4)
    p_hp, p_lp = float(params.hp.initial_pressure), float(params.lp.initial_pressure)
    states = {"A1+B2": (p_hp + 3e4, p_lp - 2e3), "A2+B1": (p_lp - 5e3, p_hp + 1e5), "shut": (0.5 * (p_hp + p_lp), 0.5 * (p_hp + p_lp))}
    for label, (p_a, p_b) in states.items():
        y = base.at[names.index("P_A")].set(p_a).at[names.index("P_B")].set(p_b)
        full = jax.jacfwd(lambda yy: model.rhs(1.0, yy, (params, exc)))(y)
        with mock.patch.object(pto, "valve_flow", lambda dp, valve, oil: 0.0 * dp):
            shut = jax.jacfwd(lambda yy: model.rhs(1.0, yy, (params, exc)))(y)
        kappa, a, b = model.low_rank_jacobian(y, params)
        assert int(jnp.sum(kappa > 0)) == (0 if label == "shut" else 2), label
        # low_rank_support names every row in which a column of a or b is nonzero.
        for k, rows in enumerate(model.low_rank_support(params)):
            outside = np.setdiff1d(np.arange(y.shape[0]), rows)
            assert not np.any(np.asarray(a)[outside, k]) and not np.any(np.asarray(b)[outside, k]), (label, k)
            assert np.all(np.asarray(a)[list(rows), k] != 0) and np.all(np.asarray(b)[list(rows), k] != 0), (label, k)
        slopes, drops = model.low_rank_switches(y, params)
        np.testing.assert_array_equal(np.asarray(slopes), np.asarray(kappa))
        # The switches are the valves' pressure drops in their flow directions, open where positive.
        p_hp_y = float(pto.accumulator_pressure(y[names.index("Q_HP")], params.hp))
        p_lp_y = float(pto.accumulator_pressure(y[names.index("Q_LP")], params.lp))
        np.testing.assert_allclose(np.asarray(drops), [p_a - p_hp_y, p_lp_y - p_a, p_b - p_hp_y, p_lp_y - p_b], rtol=1e-12)
        np.testing.assert_array_equal(np.asarray(drops > 0), np.asarray(kappa > 0))
        valves = full - shut
        np.testing.assert_allclose(
            np.asarray((a * kappa) @ b.T)[:, 1:], np.asarray(valves)[:, 1:], rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(valves)) + 1.0), err_msg=label
        )


@pytest.mark.parametrize("air", [0.0, 0.01])
def test_hand_formed_jacobian_is_that_of_the_rhs(air):
    """Compressible.jacobian against forward-mode AD of the whole rhs: at rest (every valve's
    pressure drop exactly zero, where jnp.maximum's derivative is one half), with valves A1 + B2
    open, A2 + B1 open, all shut, the buoy at rest in a stroke (friction's |V| at zero), and near
    an end stop (its exponential large); for air-free oil and with 1 % entrained air (the
    chamber rates then depend on the chamber pressures through beta_eff)."""
    from wecjax.model import Compressible

    params = eqx.tree_at(lambda p: p.oil.air_fraction, wecjax.reference_config(), air)
    model = Compressible()
    names = model.state_names(params)
    exc = wecjax.sea_excitation(jax.random.PRNGKey(0), wecjax.SeaState(4.25, 9.5), params.body, 20.0)
    rest = model.initial_state(params)
    p_hp, p_lp = float(params.hp.initial_pressure), float(params.lp.initial_pressure)
    base = rest.at[0].set(0.3).at[1].set(0.4).at[2:8].set(jnp.linspace(-0.5, 0.5, 6))
    with_p = lambda y, p_a, p_b: y.at[names.index("P_A")].set(p_a).at[names.index("P_B")].set(p_b)  # noqa: E731
    x_end = float(params.end_stop.x_end)
    states = {
        "rest": rest,
        "A1+B2": with_p(base, p_hp + 3e4, p_lp - 2e3),
        "A2+B1": with_p(base, p_lp - 5e3, p_hp + 1e5),
        "shut": with_p(base, 0.5 * (p_hp + p_lp), 0.5 * (p_hp + p_lp)),
        "V = 0": with_p(base.at[1].set(0.0), p_hp + 3e4, p_lp - 2e3),
        "end stop": with_p(base.at[0].set(x_end + 0.02).at[1].set(-0.2), p_lp - 5e3, p_hp + 1e5),
    }
    for label, y in states.items():
        want = np.asarray(jax.jacfwd(lambda yy: model.rhs(1.0, yy, (params, exc)))(y))
        got = np.asarray(model.jacobian(1.0, y, params))
        assert got.shape == want.shape, label
        # the same nonzero pattern, and the same entries to rounding, row by row
        np.testing.assert_array_equal(got != 0, want != 0, err_msg=label)
        row_scale = np.max(np.abs(want), axis=1, keepdims=True)
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=0, err_msg=label)
        assert np.all(np.abs(got - want) <= 1e-14 * row_scale), label


def test_assemble_is_a_concatenation_under_vmap_and_jvp():
    from wecjax.model import assemble

    def parts(x):
        return x[0] * 2.0, x[1:4] ** 2, jnp.sin(x[4])

    def by_concat(x):
        a, b, c = parts(x)
        return jnp.concatenate([a[None], b, c[None]])

    x = jnp.linspace(0.1, 1.3, 5)
    xs = jnp.stack([x, 2 * x, -x])
    np.testing.assert_array_equal(np.asarray(assemble(*parts(x))), np.asarray(by_concat(x)))
    np.testing.assert_array_equal(np.asarray(jax.vmap(lambda y: assemble(*parts(y)))(xs)), np.asarray(jax.vmap(by_concat)(xs)))
    np.testing.assert_allclose(np.asarray(jax.jacfwd(lambda y: assemble(*parts(y)))(x)), np.asarray(jax.jacfwd(by_concat)(x)), rtol=1e-15)
    with pytest.raises(ValueError, match="1-d"):
        assemble(jnp.ones((2, 2)))


def test_effective_bulk_modulus_derivatives_in_the_air_fraction_at_zero():
    """At x = 0 the air's power is not evaluated, but every derivative in x is still exact:
    with A = a - 1, B = a r - 1 (a = (p0/P)^(1/n), r = beta/(n P)), beta_eff = beta (1 + x A) / (1 + x B),
    so at x = 0: d/dx = beta (A - B), d2/dx2 = 2 beta B (B - A), d2/(dx dP) = beta d(A - B)/dP
    with da/dP = -a/(n P), dr/dP = -r/P. Checked in forward, reverse and mixed modes, and under
    vmap over x with 0 among the values."""
    beta, n, p0 = 1.4e9, 1.4, pto.ATMOSPHERIC_PRESSURE
    p = jnp.array([5e5, 2e6, 2e7])
    a, r = (p0 / p) ** (1 / n), beta / (n * p)
    A, B = a - 1, a * r - 1
    first, second = beta * (A - B), 2 * beta * B * (B - A)
    mixed = beta * (-a / (n * p) * (1 - r) + a * r / p)

    def f(x, pp):
        return pto.effective_bulk_modulus(pp, wecjax.Oil(density=850.0, kinematic_viscosity=4e-5, bulk_modulus=beta, air_fraction=x, air_polytropic_index=n))

    zero = jnp.asarray(0.0)
    np.testing.assert_array_equal(f(zero, p), beta)
    for d1 in (jax.jacfwd(f), jax.jacrev(f)):
        np.testing.assert_allclose(d1(zero, p), first, rtol=1e-12)
    for d2 in (jax.jacfwd(jax.jacfwd(f)), jax.jacfwd(jax.jacrev(f)), jax.jacrev(jax.jacfwd(f))):
        np.testing.assert_allclose(d2(zero, p), second, rtol=1e-10)
    for dxp in (jax.jacfwd(jax.jacrev(f, 1)), jax.jacrev(jax.jacfwd(f, 1)), jax.jacfwd(jax.jacfwd(f, 1))):
        np.testing.assert_allclose(jnp.diagonal(dxp(zero, p)), mixed, rtol=1e-10)
    xs = jnp.array([0.0, 0.01])
    np.testing.assert_allclose(jax.vmap(jax.jacfwd(f), (0, None))(xs, p)[0], first, rtol=1e-12)
    np.testing.assert_allclose(jax.vmap(f, (0, None))(xs, p)[1], f(jnp.asarray(0.01), p), rtol=1e-15)


def test_effective_bulk_modulus_limits():
    """pto.effective_bulk_modulus: beta exactly without air; with rigid oil (beta -> inf) the
    polytropic air alone, -V / (dV/dP) of V(P) = x (p0/P)^(1/n) + 1 - x by central differences;
    with real oil, to first order in P/beta of the same with the oil's volume (1 - x)(1 - P/beta)."""
    oil = wecjax.Oil(density=850.0, kinematic_viscosity=4e-5, bulk_modulus=1.4e9)
    p = jnp.array([2e5, 5e5, 2e6, 2e7, 4e7])
    np.testing.assert_array_equal(np.asarray(pto.effective_bulk_modulus(p, oil)), 1.4e9)
    p0 = pto.ATMOSPHERIC_PRESSURE
    for x, n in ((0.01, 1.4), (0.2, 1.0)):
        for beta in (1e30, 1.4e9):
            mix = wecjax.Oil(density=850.0, kinematic_viscosity=4e-5, bulk_modulus=beta, air_fraction=x, air_polytropic_index=n)

            def volume(pp):
                return x * (p0 / pp) ** (1 / n) + (1 - x) * (1 - (pp - p0) / beta)

            h = 1e-4 * np.asarray(p)
            want = -volume(np.asarray(p)) / ((volume(np.asarray(p) + h) - volume(np.asarray(p) - h)) / (2 * h))
            got = np.asarray(pto.effective_bulk_modulus(p, mix))
            np.testing.assert_allclose(got, want, rtol=1e-6 if beta > 1e20 else 0.03)
    # 1 % air: soft near the LP pressure, nearly the oil's at the HP pressure.
    one = wecjax.Oil(density=850.0, kinematic_viscosity=4e-5, bulk_modulus=1.4e9, air_fraction=0.01)
    lo, hi = (float(pto.effective_bulk_modulus(pp, one)) for pp in (5e5, 2e7))
    assert lo < 0.2e9 and hi > 0.98 * 1.4e9


def test_chamber_stiffness_is_fluid_stiffness_for_air_free_oil(params):
    x = jnp.linspace(-2.0, 2.0, 9)
    k = pto.chamber_stiffness(x, 1e7, 2e6, params.cylinder, params.oil)
    np.testing.assert_allclose(np.asarray(k), np.asarray(pto.fluid_stiffness(x, params.cylinder, params.oil.bulk_modulus)), rtol=1e-14)


def test_compressible_as_printed_differs_only_in_the_lower_chamber_volume(params):
    """The diagnostic variant's rhs is Compressible's but for dP_B/dt, scaled by
    V_B / V_B,printed = (V_B0 + alpha A_p X) / (V_B0 - alpha A_p X), the misprint of eq. 21."""
    exc = sea(params, t1=20.0)
    right, printed = wecjax.Compressible(), wecjax.CompressibleAsPrinted()
    names = right.state_names(params)
    y = right.initial_state(params).at[0].set(0.5).at[1].set(0.4)
    a, b = np.asarray(right.rhs(1.0, y, (params, exc))), np.asarray(printed.rhs(1.0, y, (params, exc)))
    i = names.index("P_B")
    assert a[i] != 0
    np.testing.assert_array_equal(np.delete(a, i), np.delete(b, i))
    cyl = params.cylinder
    vb0, s = float(cyl.chamber_volumes_at_rest[1]), float(cyl.area_ratio * cyl.piston_area) * 0.5
    assert b[i] / a[i] == pytest.approx((vb0 + s) / (vb0 - s), rel=1e-12)


@pytest.mark.slow
def test_valve_dynamics_tends_to_instant_valves(params):
    """CompressibleValveDynamics tends to Compressible as the valves' opening time, cracking and
    opening pressures shrink together (measured over 20 s at Hs = 4.25 m: max |dX| 20 mm at
    10 ms, 1e5 and 2e5 Pa; 2.0 mm at 1 ms, 1e4 and 2e4 Pa, as over 40 s): an order of magnitude
    each decade."""
    t1 = 20.0
    exc = sea(params, t1=t1)
    ref = np.asarray(wecjax.simulate(params, exc, t1=t1, save_dt=0.05, rtol=1e-8, atol=1e-8).raise_for_status().state("X"))
    errors = []
    for tau, crack in ((1e-2, 1e5), (1e-3, 1e4)):
        model = wecjax.CompressibleValveDynamics(cracking_pressure=crack, opening_pressure=2 * crack, opening_time=tau)
        sol = wecjax.simulate(params, exc, t1=t1, model=model, save_dt=0.05, rtol=1e-8, atol=1e-8, max_steps=400_000)
        errors.append(np.max(np.abs(np.asarray(sol.raise_for_status().state("X")) - ref)))
    assert errors[1] < 0.2 * errors[0] and errors[1] < 5e-3
    assert errors[0] > 1e-3  # the dynamics are not negligible at the defaults' scale


def test_valve_dynamics_passes_backflow_until_seated(params):
    """A valve still open when its drop reverses passes oil backwards (s q(|dp|) sign(dp)); a
    seated one passes none, and only a drop above its cracking pressure opens it."""
    model = wecjax.CompressibleValveDynamics()
    names = model.state_names(params)
    y = model.initial_state(params)
    p_hp = float(params.hp.initial_pressure)
    y = y.at[names.index("P_A")].set(p_hp - 2e5).at[names.index("s_A1")].set(0.5)  # A1 half open, drop -0.2 MPa
    drops, flows, _, _ = model.valve_flows(y, params)
    law = float(pto.valve_flow(2e5, params.valve, params.oil))
    assert float(flows[0]) == pytest.approx(0.5 * law, rel=1e-9)  # oil from HP back into chamber A
    assert float(flows[1]) == 0.0 and float(flows[2]) == 0.0 and float(flows[3]) == 0.0  # the others seated
    rates = model.rhs(0.0, y, (params, calm(1.0)))
    assert float(rates[names.index("s_A1")]) < 0  # closing
    seated = y.at[names.index("s_A1")].set(0.0)
    assert float(model.rhs(0.0, seated, (params, calm(1.0)))[names.index("s_A1")]) == 0.0
    cracking = y.at[names.index("s_A1")].set(0.0).at[names.index("P_A")].set(p_hp + 0.5 * model.cracking_pressure)
    assert float(model.rhs(0.0, cracking, (params, calm(1.0)))[names.index("s_A1")]) == 0.0  # below cracking: stays shut
    opening = cracking.at[names.index("P_A")].set(p_hp + 2 * model.cracking_pressure)
    assert float(model.rhs(0.0, opening, (params, calm(1.0)))[names.index("s_A1")]) > 0
