"""Retardation kernel and its state-space fit."""

import numpy as np
import pytest

import wecjax
from wecjax.config import reference_radiation_fit
from wecjax.hydro import HydroCoefficients


def test_kernel_of_a_known_damping_curve():
    # B(omega) = omega^2 exp(-omega^2):  (2/pi) int B cos(omega t) = exp(-t^2/4)(1/2 - t^2/4)/sqrt(pi).
    om = np.linspace(0.0, 7.0, 400)
    b = om**2 * np.exp(-(om**2)) + 1e-300
    h = HydroCoefficients(om, np.zeros_like(om), b, np.zeros_like(om), 0.0, 1025.0, 9.81, 50.0)
    t = np.linspace(0.0, 8.0, 33)
    exact = np.exp(-(t**2) / 4) * (0.5 - t**2 / 4) / np.sqrt(np.pi)
    np.testing.assert_allclose(wecjax.retardation_kernel(h, t), exact, atol=2e-5 * exact.max())


def test_fig3_kernel_shape(hydro):
    # Paper Fig. 3 (WAMIT): peak ~1.1e5 kg/s^2 at t = 0, negative lobe ~ -4e4 near 2 s, decayed by 10 s.
    t = np.linspace(0.0, 15.0, 301)
    k = wecjax.retardation_kernel(hydro, t)
    assert np.argmax(k) == 0 and k[0] == pytest.approx(1.1e5, rel=0.15)
    assert t[np.argmin(k)] == pytest.approx(2.0, abs=0.5)
    assert k.min() == pytest.approx(-4e4, rel=0.2)
    assert np.max(np.abs(k[t >= 10.0])) < 0.02 * k[0]


def test_state_space_matches_kernel_and_is_stable():
    fit = reference_radiation_fit(5.0, 6)
    assert fit.ss.order == 6
    assert fit.max_real_eigenvalue < 0
    assert fit.kernel_error < 0.01
    # Against the table itself (not the kernel it was fitted to): B(omega) ...
    assert fit.damping_error < 0.01
    # ... and A(omega), which the fit never saw: Kramers-Kronig consistency of Hulme's table.
    assert fit.added_mass_error < 0.05


def test_fit_improves_with_order(hydro):
    errors = [wecjax.fit_state_space(hydro, n).kernel_error for n in (2, 4, 6)]
    assert errors[0] > errors[1] > errors[2]


def test_bad_order_raises(hydro):
    with pytest.raises(ValueError, match="order"):
        wecjax.fit_state_space(hydro, 0)
