"""Power spectral density of the high-pass filtered motion (paper Figs. 8, 11, 12).

The record is cut into segments (the streaming chunks), each one detrended (mean removed),
Hann-windowed and Fourier transformed; periodograms are averaged (Welch, no overlap). The
one-sided density per unit angular frequency is S(omega) = dt |sum_n w_n x_n e^{-i omega t_n}|^2
/ (pi N mean(w^2)), so that int_0^{pi/dt} S d omega is the variance [m^2 s/rad]. The high
pass is ideal: bins below ``cutoff`` [rad/s] (default 3 rad/s: above the 0.25-2.5 rad/s wave
band, below omega_min) are zeroed, as the paper filters out the low frequencies before its FFT.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["segment_periodogram", "psd_frequencies", "high_pass"]


def psd_frequencies(n: int, dt: float):
    """Angular frequencies [rad/s] of an n-sample segment's one-sided periodogram."""
    return 2.0 * jnp.pi * jnp.fft.rfftfreq(n, dt)


def segment_periodogram(x, dt: float):
    """One-sided PSD per rad/s of one segment [m^2 s/rad] (see module docstring)."""
    x = jnp.asarray(x)
    n = x.shape[-1]
    window = jnp.hanning(n)
    spec = jnp.fft.rfft((x - jnp.mean(x, axis=-1, keepdims=True)) * window, axis=-1)
    psd = dt * jnp.abs(spec) ** 2 / (jnp.pi * n * jnp.mean(window**2))
    # DC and Nyquist bins are not doubled in a one-sided density.
    psd = psd.at[..., 0].multiply(0.5)
    if n % 2 == 0:
        psd = psd.at[..., -1].multiply(0.5)
    return psd


def high_pass(omega, psd, cutoff: float = 3.0):
    """The PSD with bins below ``cutoff`` [rad/s] set to zero."""
    return jnp.where(omega >= cutoff, psd, 0.0)
