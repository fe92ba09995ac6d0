"""Radiation memory: the retardation kernel K(t) and its state-space approximation.

Cummins' radiation force is F_R = -A_inf dV/dt - int_0^t K(t - s) V(s) ds with
K(t) = (2/pi) int_0^inf B(omega) cos(omega t) domega. The convolution is replaced by the
linear system dz/dt = A_r z + B_r V, F_conv = C_r z, with C_r exp(A_r t) B_r ~ K(t).

The fit is the Eigensystem Realization Algorithm (Kung 1978; Juang & Pappa 1985): the kernel
samples K(k dt) are the Markov parameters C Ad^k B of the sampled system, a truncated SVD of
their Hankel matrix gives a balanced realization (Ad, B, C) of the chosen order, and
A_r = log(Ad)/dt. It is exact for a kernel that is a sum of damped exponentials and needs no
initial guess. The states are then rescaled so that B_r has unit entries (z then has the
magnitude of a displacement), which keeps solver tolerances meaningful.

Pre-processing, in numpy. The result enters the model as a :class:`RadiationStateSpace` pytree.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import numpy as np
import scipy.linalg

from .hydro import HydroCoefficients

__all__ = ["RadiationStateSpace", "RadiationFit", "retardation_kernel", "fit_state_space"]


class RadiationStateSpace(eqx.Module):
    """dz/dt = A z + B V; radiation memory force C z [N]. Shapes (n, n), (n,), (n,)."""

    A: jax.Array
    B: jax.Array
    C: jax.Array

    @property
    def order(self) -> int:
        return int(np.shape(self.B)[0])

    def kernel(self, t) -> np.ndarray:
        """K(t) [kg/s^2] of the realization, C exp(A t) B, for t >= 0 (numpy)."""
        A, B, C = (np.asarray(v) for v in (self.A, self.B, self.C))
        return np.array([C @ scipy.linalg.expm(A * ti) @ B for ti in np.atleast_1d(t)])

    def frequency_response(self, omega) -> np.ndarray:
        """K(i omega) = C (i omega I - A)^-1 B = B_rad(omega) + i omega (A(omega) - A_inf)."""
        A, B, C = (np.asarray(v) for v in (self.A, self.B, self.C))
        n = A.shape[0]
        return np.array([C @ np.linalg.solve(1j * w * np.eye(n) - A, B) for w in np.atleast_1d(omega)])


@dataclasses.dataclass(frozen=True)
class RadiationFit:
    """A state-space fit and how good it is.

    Attributes:
        ss: the fitted realization.
        t: kernel sample times [s]; kernel: K(t) from B(omega) [kg/s^2]; kernel_fit: the fit's K(t).
        kernel_error: ||K_fit - K|| / ||K|| over the samples (L2) [-].
        damping_error: max |B_fit(omega) - B(omega)| / max B over the table frequencies [-].
        added_mass_error: max |A_fit(omega) - A(omega)| / A_inf over the table frequencies [-]
            (A_fit = A_inf + Im K(i omega)/omega).
        max_real_eigenvalue: the largest real part of A_r's eigenvalues [1/s] (< 0: stable).
        hankel_singular_values: the Hankel singular values (how much each extra order buys).
    """

    ss: RadiationStateSpace
    t: np.ndarray
    kernel: np.ndarray
    kernel_fit: np.ndarray
    kernel_error: float
    damping_error: float
    added_mass_error: float
    max_real_eigenvalue: float
    hankel_singular_values: np.ndarray

    def summary(self) -> dict:
        return {
            "order": self.ss.order,
            "kernel_rel_l2_error": self.kernel_error,
            "damping_max_rel_error": self.damping_error,
            "added_mass_max_rel_error": self.added_mass_error,
            "max_real_eigenvalue": self.max_real_eigenvalue,
        }


def retardation_kernel(hydro: HydroCoefficients, t, *, omega_max_factor: float = 10.0, n_omega: int = 40001) -> np.ndarray:
    """K(t) = (2/pi) int_0^inf B(omega) cos(omega t) domega [kg/s^2] (Ogilvie 1964).

    The integral runs to ``omega_max_factor`` times the last tabulated frequency, B continued
    by its fitted power-law tail (see :class:`~wecjax.hydro.HydroCoefficients`); the part left
    out is bounded by (2/pi) B(w_c) w_c / (p - 1) (w_c/w_max)^(p-1), negligible for p > 3.
    Integration is by the trapezoidal rule on a uniform grid.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    omega = np.linspace(0.0, omega_max_factor * hydro.omega[-1], n_omega)
    b = hydro.damping_at(omega)
    weights = np.full(n_omega, omega[1] - omega[0])
    weights[[0, -1]] *= 0.5
    return (2.0 / np.pi) * (np.cos(np.outer(t, omega)) @ (weights * b))


def fit_state_space(hydro: HydroCoefficients, order: int = 6, *, dt: float = 0.1, duration: float = 30.0) -> RadiationFit:
    """Fit a radiation state space of ``order`` to K(t) sampled every ``dt`` over ``duration`` [s]."""
    if not (isinstance(order, (int, np.integer)) and order >= 1):
        raise ValueError(f"radiation order must be a positive integer, got {order!r}")
    n_samples = int(round(duration / dt)) + 1
    if n_samples < 2 * order + 2:
        raise ValueError("too few kernel samples for this order: lengthen duration or shorten dt")
    t = dt * np.arange(n_samples)
    k = retardation_kernel(hydro, t)
    half = (n_samples - 1) // 2
    h0 = scipy.linalg.hankel(k[:half], k[half - 1 : 2 * half - 1])
    h1 = scipy.linalg.hankel(k[1 : half + 1], k[half : 2 * half])
    u, s, vt = np.linalg.svd(h0)
    if order > np.count_nonzero(s > s[0] * 1e-14):
        raise ValueError(f"order {order} exceeds the numerical rank of the kernel's Hankel matrix")
    sr = np.sqrt(s[:order])
    un, vn = u[:, :order], vt[:order, :].T
    ad = (un / sr).T @ h1 @ (vn / sr)
    b = sr * vt[:order, 0]
    c = un[0, :] * sr
    evals, evecs = np.linalg.eig(ad)
    if np.any(np.abs(evals) >= 1.0) or np.any((np.abs(evals.imag) < 1e-12) & (evals.real <= 0)):
        raise ValueError("the sampled realization is unstable or has negative real poles: change dt or order")
    a = np.real(evecs @ np.diag(np.log(evals) / dt) @ np.linalg.inv(evecs))
    # Rescale states so that B has unit entries: z = D z', A' = D^-1 A D, B' = D^-1 B, C' = C D.
    d = np.where(np.abs(b) > 0, np.abs(b), 1.0)
    a, b, c = a * d[None, :] / d[:, None], b / d, c * d
    ss = RadiationStateSpace(A=a, B=b, C=c)
    k_fit = ss.kernel(t)
    pos = hydro.omega > 0
    resp = ss.frequency_response(hydro.omega[pos])
    b_fit = resp.real
    a_fit = hydro.added_mass_inf + resp.imag / hydro.omega[pos]
    return RadiationFit(
        ss=ss,
        t=t,
        kernel=k,
        kernel_fit=k_fit,
        kernel_error=float(np.linalg.norm(k_fit - k) / np.linalg.norm(k)),
        damping_error=float(np.max(np.abs(b_fit - hydro.damping[pos])) / np.max(hydro.damping)),
        added_mass_error=float(np.max(np.abs(a_fit - hydro.added_mass[pos])) / hydro.added_mass_inf),
        max_real_eigenvalue=float(np.max(np.linalg.eigvals(a).real)),
        hankel_singular_values=s[: 2 * order + 4],
    )
