"""Spectra, realizations and the tabulated excitation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from wecjax.waves import excitation_history


def _m0(density, hs, tp):
    om = np.linspace(1e-3, 40.0, 400001)
    return np.trapezoid(np.asarray(density(om, hs, tp)), om)


def test_bretschneider_zeroth_moment_and_peak():
    hs, tp = 4.25, 9.5
    assert _m0(wecjax.bretschneider, hs, tp) == pytest.approx(hs**2 / 16, rel=1e-4)
    om = np.linspace(0.2, 2.0, 20001)
    assert om[np.argmax(wecjax.bretschneider(om, hs, tp))] == pytest.approx(2 * np.pi / tp, rel=1e-3)


def test_jonswap_normalisation_and_limit():
    hs, tp = 2.0, 8.0
    for gamma in (1.0, 3.3, 7.0):
        assert _m0(lambda o, h, t: wecjax.jonswap(o, h, t, gamma), hs, tp) == pytest.approx(hs**2 / 16, rel=0.02)
    om = np.linspace(0.3, 3.0, 50)
    np.testing.assert_allclose(wecjax.jonswap(om, hs, tp, 1.0), wecjax.bretschneider(om, hs, tp), rtol=1e-12)


def test_realization_energy_and_keys():
    sea = wecjax.SeaState(hs=4.25, tp=9.5)
    w = wecjax.realize(jax.random.PRNGKey(0), sea)
    assert w.omega.shape == (225,)
    np.testing.assert_allclose(np.diff(w.omega), 0.01, rtol=1e-9)
    # sum a_i^2 / 2 is the band's share of m0 = Hs^2/16 (the 0.25-2.5 rad/s band holds ~all of it).
    assert float(jnp.sum(w.amplitude**2) / 2) == pytest.approx(4.25**2 / 16, rel=0.01)
    w2 = wecjax.realize(jax.random.PRNGKey(1), sea)
    assert not np.allclose(w.phase, w2.phase)
    np.testing.assert_array_equal(w.phase, wecjax.realize(jax.random.PRNGKey(0), sea).phase)
    assert np.all((w.phase >= 0) & (w.phase < 2 * np.pi))


def test_paper_scheme_is_periodic_and_stratified_is_not():
    sea = wecjax.SeaState(hs=1.5, tp=9.5)
    key = jax.random.PRNGKey(3)
    period = 2 * np.pi / 0.01
    t = np.linspace(0.0, 50.0, 101)
    for scheme, periodic in (("paper", True), ("stratified", False)):
        w = wecjax.realize(key, sea, scheme=scheme)
        a, b = np.asarray(w.elevation(t)), np.asarray(w.elevation(t + period))
        assert np.allclose(a, b, atol=1e-6) == periodic, scheme


def test_excitation_interpolant_matches_direct_sum(hydro):
    sea = wecjax.SeaState(hs=4.25, tp=9.5)
    w = wecjax.realize(jax.random.PRNGKey(0), sea)
    exc = excitation_history(w, hydro.omega, hydro.excitation, 100.0)
    t = np.random.default_rng(0).uniform(0.0, 100.0, 500)
    gain = np.interp(np.asarray(w.omega), hydro.omega, hydro.excitation)
    direct = np.cos(np.outer(t, w.omega) + np.asarray(w.phase)) @ (np.asarray(w.amplitude) * gain)
    got = np.asarray(jax.vmap(exc)(jnp.asarray(t)))
    assert np.max(np.abs(got - direct)) < 1e-4 * np.max(np.abs(direct))
    # Fig. 6: excitation within about +-2e6 N at Hs = 4.25 m.
    assert 5e5 < np.max(np.abs(direct)) < 2.5e6


@pytest.mark.parametrize("t0, n, row", [(0.0, 1001, None), (1450.0, 501, None), (1450.0, 501, 22), (37.3, 230, 7), (0.0, 7, 1)])
def test_excitation_table_matches_direct_sum_at_grid_points(hydro, t0, n, row):
    # The table (angle-addition form, rows of `row` points) against the direct sum of the
    # harmonics in numpy, F and dF/dt, at every grid point; late starts have large phases.
    w = wecjax.realize(jax.random.PRNGKey(3), wecjax.SeaState(hs=4.25, tp=9.5), scheme="stratified")
    dt = 0.1
    exc = jax.jit(lambda t_start: excitation_history(w, hydro.omega, hydro.excitation, None, t0=t_start, dt=dt, n=n, row=row))(t0)
    t = t0 + dt * np.arange(n)
    fa = np.asarray(w.amplitude) * np.interp(np.asarray(w.omega), hydro.omega, hydro.excitation)
    arg = np.outer(t, np.asarray(w.omega)) + np.asarray(w.phase)
    force, rate = np.cos(arg) @ fa, -(np.sin(arg) @ (fa * np.asarray(w.omega)))
    assert exc.force.shape == (n,) and exc.rate.shape == (n,)
    # Both sides round the phase omega t (up to ~400 rad here) differently: ~1e-13 of the amplitude sum.
    assert np.max(np.abs(np.asarray(exc.force) - force)) < 1e-12 * np.sum(fa)
    assert np.max(np.abs(np.asarray(exc.rate) - rate)) < 1e-12 * np.sum(fa * np.asarray(w.omega))


def test_excitation_row_must_be_positive(hydro):
    w = wecjax.realize(jax.random.PRNGKey(0), wecjax.SeaState(hs=4.25, tp=9.5))
    for row in (0, 2.5, True):
        with pytest.raises(ValueError, match="row"):
            excitation_history(w, hydro.omega, hydro.excitation, 10.0, row=row)
    # any integral type will do
    same = excitation_history(w, hydro.omega, hydro.excitation, 10.0, row=np.int64(7))
    np.testing.assert_array_equal(same.force, excitation_history(w, hydro.omega, hydro.excitation, 10.0, row=7).force)


def test_excitation_is_differentiable_in_hs(hydro):
    # F is linear in Hs, so dF/dHs = F/Hs exactly.
    key = jax.random.PRNGKey(0)

    def force(hs, t):
        w = wecjax.realize(key, wecjax.SeaState(hs=hs, tp=9.5))
        return excitation_history(w, hydro.omega, hydro.excitation, 20.0)(t)

    g = jax.grad(force)(2.0, 7.3)
    assert float(g) == pytest.approx(float(force(2.0, 7.3)) / 2.0, rel=1e-10)
    assert np.isfinite(float(jax.grad(lambda tp: wecjax.realize(key, wecjax.SeaState(2.0, tp)).amplitude.sum())(9.0)))


@pytest.mark.parametrize("kw", [dict(hs=0.0), dict(hs=-1.0), dict(tp=float("nan")), dict(gamma=0.5), dict(spectrum="pm")])
def test_bad_sea_state_raises(kw):
    with pytest.raises(ValueError):
        wecjax.SeaState(**kw)
