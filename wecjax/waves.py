"""Irregular waves: spectra, random realizations and the excitation-force history.

Spectra are one-sided, in angular frequency, S(omega) [m^2 s/rad], parameterised by the
significant wave height Hs [m] and peak period Tp [s].

A realization is a sum of harmonics, zeta(t) = sum_i a_i cos(omega_i t + phi_i), with
a_i = sqrt(2 S(omega_i) d_omega) and phases uniform on [0, 2 pi) drawn from a JAX PRNG key, so
an ensemble is ``jax.vmap`` over keys. Two frequency schemes:

* ``"paper"``: equally spaced omega_i (Yang et al. 2010: 225 harmonics, d_omega = 0.01 rad/s on
  0.25-2.5 rad/s). The record then repeats itself every 2 pi / d_omega (~628 s), shorter than
  the paper's 1500 s, so later statistics see the same sea again.
* ``"stratified"``: one frequency drawn uniformly inside each bin
  (omega_i = omega_lo + (i + u_i) d_omega, u_i uniform on [0, 1)). Incommensurate frequencies: the record does not
  repeat, while the spectrum and its discretisation are unchanged in expectation.

The excitation force is F(t) = sum_i a_i |F_exc(omega_i)| cos(omega_i t + phi_i). Using only
the magnitude |F_exc| is exact in distribution: the excitation's phase adds a deterministic
offset to a uniform random phase. Evaluating 225 cosines at every implicit stage is wasteful,
so F and dF/dt are tabulated once on a uniform grid and the solver evaluates a piecewise cubic
Hermite interpolant (:class:`ExcitationHistory`). Its error is below
(omega_max dt)^4/384 of the amplitude (about 1e-5 for dt = 0.1 s, omega_max = 2.5 rad/s).
Everything is jnp, so F is differentiable with respect to Hs, Tp and the body's |F_exc| table.
"""

from __future__ import annotations

import math
import numbers

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "SeaState",
    "MeasuredSea",
    "bretschneider",
    "jonswap",
    "WaveComponents",
    "realize",
    "ExcitationHistory",
    "excitation_history",
]


class SeaState(eqx.Module):
    """An irregular sea state.

    Attributes:
        hs: significant wave height [m].
        tp: peak period [s].
        spectrum: "bretschneider" (= Pierson-Moskowitz in (Hs, Tp) form) or "jonswap" (static).
        gamma: JONSWAP peak enhancement factor [-] (unused for Bretschneider).
    """

    hs: float | jax.Array = 4.25
    tp: float | jax.Array = 9.5
    spectrum: str = eqx.field(static=True, default="bretschneider")
    gamma: float | jax.Array = 3.3

    def __check_init__(self):
        if self.spectrum not in ("bretschneider", "jonswap"):
            raise ValueError(f"SeaState.spectrum must be 'bretschneider' or 'jonswap', got {self.spectrum!r}")
        for name in ("hs", "tp", "gamma"):
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                continue
            v = np.asarray(value, dtype=float)
            if not np.all(np.isfinite(v)) or not np.all(v > 0):
                raise ValueError(f"SeaState.{name} must be a positive finite number, got {value!r}")
        if not isinstance(self.gamma, jax.core.Tracer) and not np.all(np.asarray(self.gamma, dtype=float) >= 1.0):
            raise ValueError(f"SeaState.gamma must be >= 1, got {self.gamma!r}")

    def density(self, omega) -> jax.Array:
        """S(omega) [m^2 s/rad]."""
        if self.spectrum == "bretschneider":
            return bretschneider(omega, self.hs, self.tp)
        return jonswap(omega, self.hs, self.tp, self.gamma)


class MeasuredSea(eqx.Module):
    """A sea state given by a measured spectrum, its shape kept as measured.

    S(omega) is linear between the measured bands and zero outside them, so a realization's
    harmonics sample the measured shape. Build it from a buoy's S(f) with :meth:`from_hz`.

    Attributes:
        omega: band frequencies [rad/s], increasing.
        values: S(omega) at those bands [m^2 s/rad].
    """

    omega: jax.Array
    values: jax.Array

    def __check_init__(self):
        if isinstance(self.values, jax.core.Tracer) or isinstance(self.omega, jax.core.Tracer):
            return
        w, v = np.asarray(self.omega, float), np.asarray(self.values, float)
        if w.ndim != 1 or w.shape != v.shape or w.size < 2 or np.any(np.diff(w) <= 0):
            raise ValueError("MeasuredSea needs increasing band frequencies and one density per band")
        if not np.all(np.isfinite(v) & (v >= 0)):
            raise ValueError("MeasuredSea: the spectral density must be finite and non-negative")

    @classmethod
    def from_hz(cls, f, s) -> "MeasuredSea":
        """From S(f) [m^2/Hz] over f [Hz] (NDBC, MHKiT): omega = 2 pi f, S(omega) = S(f) / (2 pi)."""
        f = jnp.asarray(f, dtype=jnp.float64)
        return cls(omega=2.0 * jnp.pi * f, values=jnp.asarray(s, dtype=jnp.float64) / (2.0 * jnp.pi))

    def density(self, omega) -> jax.Array:
        """S(omega) [m^2 s/rad]."""
        return jnp.interp(jnp.asarray(omega), self.omega, self.values, left=0.0, right=0.0)


def bretschneider(omega, hs, tp) -> jax.Array:
    """S(omega) = 5/16 Hs^2 wp^4 omega^-5 exp(-5/4 (wp/omega)^4), wp = 2 pi / Tp.

    Its zeroth moment is exactly Hs^2/16 (so Hs = 4 sqrt(m0)).
    """
    omega = jnp.asarray(omega)
    wp = 2.0 * jnp.pi / tp
    safe = jnp.where(omega > 0, omega, 1.0)
    s = 5.0 / 16.0 * hs**2 * wp**4 * safe**-5 * jnp.exp(-1.25 * (wp / safe) ** 4)
    return jnp.where(omega > 0, s, 0.0)


def jonswap(omega, hs, tp, gamma=3.3) -> jax.Array:
    """JONSWAP: A_gamma S_PM(omega) gamma^r, r = exp(-(omega - wp)^2 / (2 sigma^2 wp^2)),
    sigma = 0.07 (omega <= wp) or 0.09, A_gamma = 1 - 0.287 ln(gamma) (DNV-RP-C205, sec. 3.5.5).

    A_gamma keeps m0 within about 1 % of Hs^2/16 for 1 <= gamma <= 7; gamma = 1 is Bretschneider.
    """
    omega = jnp.asarray(omega)
    wp = 2.0 * jnp.pi / tp
    sigma = jnp.where(omega <= wp, 0.07, 0.09)
    r = jnp.exp(-((omega - wp) ** 2) / (2.0 * sigma**2 * wp**2))
    return (1.0 - 0.287 * jnp.log(gamma)) * bretschneider(omega, hs, tp) * gamma**r


class WaveComponents(eqx.Module):
    """The harmonics of one realization: omega [rad/s], amplitude [m], phase [rad]."""

    omega: jax.Array
    amplitude: jax.Array
    phase: jax.Array

    def elevation(self, t) -> jax.Array:
        """Free-surface elevation zeta(t) [m] at the body."""
        t = jnp.asarray(t)[..., None]
        return jnp.sum(self.amplitude * jnp.cos(self.omega * t + self.phase), axis=-1)


def realize(
    key: jax.Array,
    sea: SeaState,
    *,
    n_harmonics: int = 225,
    omega_min: float = 0.25,
    omega_max: float = 2.5,
    scheme: str = "paper",
) -> WaveComponents:
    """Draw one realization. ``scheme``: "paper" (equally spaced) or "stratified" (aperiodic).

    With the defaults (the paper's), d_omega = (2.5 - 0.25)/225 = 0.01 rad/s. The paper's
    "225 harmonics, d_omega = 0.01, 0.25 <= omega <= 2.5" fits 226 values; we take
    omega_i = omega_min + i d_omega, i = 0..224 (0.25-2.49 rad/s): integer multiples of d_omega,
    so the record has period exactly 2 pi / d_omega, as the paper's must (bin centres would
    instead make it anti-periodic with that period). "stratified" draws omega_i uniformly in
    [omega_min + i d_omega, omega_min + (i + 1) d_omega).
    """
    if scheme not in ("paper", "stratified"):
        raise ValueError(f"scheme must be 'paper' or 'stratified', got {scheme!r}")
    if not (0 <= omega_min < omega_max) or n_harmonics < 1:
        raise ValueError("need 0 <= omega_min < omega_max and n_harmonics >= 1")
    d_omega = (omega_max - omega_min) / n_harmonics
    k_phase, k_freq = jax.random.split(key)
    i = jnp.arange(n_harmonics)
    if scheme == "paper":
        offset = jnp.zeros(n_harmonics)
    else:
        offset = jax.random.uniform(k_freq, (n_harmonics,), dtype=jnp.float64)
    omega = omega_min + (i + offset) * d_omega
    amplitude = jnp.sqrt(2.0 * sea.density(omega) * d_omega)
    phase = jax.random.uniform(k_phase, (n_harmonics,), dtype=jnp.float64, maxval=2.0 * jnp.pi)
    return WaveComponents(omega=omega, amplitude=amplitude, phase=phase)


class ExcitationHistory(eqx.Module):
    """F_exc(t) [N] tabulated with its derivative on t0 + k dt; cubic Hermite in between.

    Outside the table the end values are held (and ``simulate`` refuses a span beyond it).
    """

    t0: jax.Array
    dt: jax.Array
    force: jax.Array
    rate: jax.Array

    @property
    def t1(self):
        return self.t0 + self.dt * (self.force.shape[-1] - 1)

    def __call__(self, t) -> jax.Array:
        n = self.force.shape[-1]
        s = (t - self.t0) / self.dt
        k = jnp.clip(jnp.floor(s), 0, n - 2).astype(jnp.int32)
        u = jnp.clip(s - k, 0.0, 1.0)
        f0, f1 = self.force[k], self.force[k + 1]
        d0, d1 = self.rate[k] * self.dt, self.rate[k + 1] * self.dt
        u2, u3 = u * u, u * u * u
        return (2 * u3 - 3 * u2 + 1) * f0 + (u3 - 2 * u2 + u) * d0 + (-2 * u3 + 3 * u2) * f1 + (u3 - u2) * d1


def excitation_history(
    waves: WaveComponents,
    omega_table,
    excitation_table,
    t1: float,
    *,
    t0: float = 0.0,
    dt: float = 0.1,
    row: int | None = None,
    n: int | None = None,
) -> ExcitationHistory:
    """Tabulate F_exc(t) on [t0, t1] every ``dt`` [s].

    ``omega_table``/``excitation_table`` give |F_exc|/zeta [N/m] of the body (e.g.
    :class:`~wecjax.hydro.HydroCoefficients` ``omega``/``excitation``), linearly interpolated
    at the wave frequencies (differentiably in the table values). The grid is summed over the
    harmonics in rows of ``row`` points (default: about the square root of the number of
    points; see the comment below for how), so memory and trigonometric evaluations are
    n_harmonics x (n / ``row`` + ``row``) per realization instead of n_harmonics x n. Passing
    the number of grid points ``n`` instead (``t1`` is then ignored) lets ``t0`` be traced, as
    when a long record is tabulated chunk by chunk inside a scan.
    """
    if n is None:
        n = int(round((t1 - t0) / dt)) + 1
    if row is None:
        row = math.isqrt(n - 1) + 1
    if not (isinstance(row, numbers.Integral) and not isinstance(row, bool) and row >= 1):
        raise ValueError(f"row must be a positive number of grid points, got {row!r}")
    # Grid point row * r + j, j < row, is tabulated by the angle-addition formula,
    # cos(A + B) = cos A cos B - sin A sin B with A = omega (t0 + dt row r) + phi and
    # B = omega dt j: cosines and sines of A (per row) and of B (once) instead of one per grid
    # point and harmonic, and the sums over harmonics as matrix products, for a rounding error of
    # a few ulp of the amplitude (measured against the direct sum in tests/test_waves.py).
    # No loop over the rows: inside a loop compiled as one kernel (fused.request_loop_kernels)
    # the products ran through XLA's own loop emitter instead of Eigen, and the table took a
    # tenth of a fused ensemble's time.
    n_rows = -(-n // row)
    gain = jnp.interp(waves.omega, jnp.asarray(omega_table), jnp.asarray(excitation_table))
    fa = waves.amplitude * gain
    b_arg = (dt * jnp.arange(row))[:, None] * waves.omega[None, :]
    cos_b, sin_b = jnp.cos(b_arg).T, jnp.sin(b_arg).T  # (harmonics, row)
    a_arg = (t0 + (dt * row) * jnp.arange(n_rows))[:, None] * waves.omega[None, :] + waves.phase[None, :]
    cos_a, sin_a = jnp.cos(a_arg), jnp.sin(a_arg)  # (rows, harmonics)
    force = ((cos_a * fa) @ cos_b - (sin_a * fa) @ sin_b).reshape(-1)
    rate = (-((sin_a * (fa * waves.omega)) @ cos_b + (cos_a * (fa * waves.omega)) @ sin_b)).reshape(-1)
    return ExcitationHistory(
        t0=jnp.asarray(t0, dtype=jnp.float64),
        dt=jnp.asarray(dt, dtype=jnp.float64),
        force=force[:n],
        rate=rate[:n],
    )
