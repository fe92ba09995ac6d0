"""Archard wear of the cylinder bore and the piston ring (paper Section 4).

Archard: worn volume = k N s. With the contact pressure taken as the sealed pressure
P = max(P_A, P_B) (Nikas 2003), the wear depth is h = k P s.

* Bore at level X: every ring crossing slides the bore by the ring thickness t_R, so over a
  time T with n(X) crossings at mean sealed pressure P_bar(X),
  h_b(X) = k P_bar(X) n(X) t_R and the rate is h_b_dot(X) = k P_bar(X) kappa(X) t_R, with the
  crossing rate kappa = n / T (paper eqs. 31-35). Since P_bar n = sum of P over crossings,
  h_b_dot = k t_R (sum over crossings of P) / T.
* Ring: it slides the whole path, h_ring = k int P |V| dt (eq. 30 with s = int |V| dt, eq. 37).

Units: k [m^2/N] (paper: 1e-18), t_R [m] (paper: 3 mm), pressures [Pa], rates [m/s].
"""

from __future__ import annotations

import equinox as eqx

__all__ = ["WearParameters", "bore_wear_rate", "ring_wear_rate"]


class WearParameters(eqx.Module):
    """wear_coefficient k [m^2/N]; ring_thickness t_R [m]."""

    wear_coefficient: float = 1e-18
    ring_thickness: float = 3e-3


def bore_wear_rate(pressure_sum_at_crossings, duration, wear: WearParameters = WearParameters()):
    """h_b_dot(X) = k t_R (sum of sealed pressure over the crossings of X) / T [m/s]."""
    return wear.wear_coefficient * wear.ring_thickness * pressure_sum_at_crossings / duration


def ring_wear_rate(pressure_times_speed_integral, duration, wear: WearParameters = WearParameters()):
    """h_ring_dot = k (int P |V| dt) / T [m/s]."""
    return wear.wear_coefficient * pressure_times_speed_integral / duration
