"""Frequency-domain hydrodynamics of a heaving body.

Two sources of coefficients:

* :func:`hemisphere` — a floating hemisphere (sphere half immersed) of any radius in deep
  water, from Hulme (1982), *The wave forces acting on a floating hemisphere undergoing
  forced periodic oscillations*, J. Fluid Mech. 121. The table (``data/hulme_1982_hemisphere_heave.dat``)
  gives the non-dimensional added mass mu = A/(2/3 pi rho a^3) and damping
  lambda = B/(2/3 pi rho a^3 omega) against ka = omega^2 a / g; it scales to any radius a.
* :func:`from_capytaine` — any heaving body from a Capytaine dataset (netCDF, xarray).

The excitation magnitude of the hemisphere follows from the Haskind relation for an
axisymmetric body in deep water, |F_exc|/zeta = sqrt(2 rho g^3 B(omega) / omega^3). Only its
magnitude is used: with uniformly random wave phases the excitation phase is absorbed into
the random phase, so it changes no statistic (see :mod:`wecjax.waves`).

Everything here is numpy: these are pre-processing steps run once per body.
"""

from __future__ import annotations

import dataclasses
from importlib import resources

import numpy as np

__all__ = ["HydroCoefficients", "hemisphere", "from_capytaine", "irregular_frequencies", "capytaine_mass_and_stiffness", "load_hulme_table"]

# High-frequency limit of the hemisphere's heave added mass, mu(ka -> inf) = 0.5 (Hulme 1982,
# Table 1; the tabulated values approach it from below: 0.4771 at ka = 10).
HULME_MU_INFINITY = 0.5


@dataclasses.dataclass(frozen=True)
class HydroCoefficients:
    """Heave hydrodynamic coefficients of one body on a frequency grid.

    Attributes:
        omega: angular frequencies [rad/s], increasing, shape (n,).
        added_mass: A(omega) [kg].
        damping: radiation damping B(omega) [kg/s].
        excitation: excitation force magnitude per unit wave amplitude |F_exc|/zeta [N/m].
        added_mass_inf: A at infinite frequency [kg].
        rho: water density [kg/m^3].
        g: gravity [m/s^2].
        damping_tail_exponent: B(omega) ~ omega^(-p) beyond the last frequency; p [-]. Used
            to continue B(omega) when integrating the retardation kernel.
    """

    omega: np.ndarray
    added_mass: np.ndarray
    damping: np.ndarray
    excitation: np.ndarray
    added_mass_inf: float
    rho: float
    g: float
    damping_tail_exponent: float

    def __post_init__(self):
        om = np.asarray(self.omega, dtype=float)
        for name in ("added_mass", "damping", "excitation"):
            if np.shape(getattr(self, name)) != om.shape:
                raise ValueError(f"HydroCoefficients.{name} must have the shape of omega {om.shape}")
        if om.ndim != 1 or om.size < 4 or np.any(np.diff(om) <= 0) or om[0] < 0:
            raise ValueError("HydroCoefficients.omega must be >= 0, strictly increasing, with >= 4 values")
        b = np.asarray(self.damping, dtype=float)
        if np.any(~np.isfinite(b)):
            raise ValueError(f"HydroCoefficients.damping must be finite; it is not at omega = {_listed(om[~np.isfinite(b)])} rad/s")
        negative = b < -1e-9 * np.max(np.abs(b))
        if np.any(negative):
            raise ValueError(
                f"HydroCoefficients.damping must be non-negative; it is negative at omega = {_listed(om[negative])} rad/s "
                "(in BEM output, typically irregular frequencies: drop them, e.g. from_capytaine(..., "
                "drop_frequencies='irregular'), or cut the table with max_frequency)"
            )

    def damping_at(self, omega) -> np.ndarray:
        """B(omega) [kg/s]: monotone cubic interpolation inside the table, the fitted power-law
        tail above it, and B -> 0 linearly towards omega = 0 below it."""
        from scipy.interpolate import PchipInterpolator

        omega = np.asarray(omega, dtype=float)
        om, b = self.omega, np.maximum(self.damping, 0.0)
        if om[0] > 0:
            om, b = np.concatenate([[0.0], om]), np.concatenate([[0.0], b])
        inside = PchipInterpolator(om, b, extrapolate=False)(np.clip(omega, 0, om[-1]))
        tail = b[-1] * (np.maximum(omega, om[-1]) / om[-1]) ** (-self.damping_tail_exponent)
        return np.where(omega <= om[-1], inside, tail)

    def added_mass_at(self, omega) -> np.ndarray:
        """A(omega) [kg], monotone cubic interpolation; constant extrapolation outside."""
        from scipy.interpolate import PchipInterpolator

        omega = np.clip(np.asarray(omega, dtype=float), self.omega[0], self.omega[-1])
        return PchipInterpolator(self.omega, self.added_mass)(omega)

    def excitation_at(self, omega) -> np.ndarray:
        """|F_exc|/zeta [N/m] at omega, monotone cubic interpolation (0 outside the table)."""
        from scipy.interpolate import PchipInterpolator

        omega = np.asarray(omega, dtype=float)
        out = PchipInterpolator(self.omega, self.excitation, extrapolate=False)(omega)
        return np.nan_to_num(out, nan=0.0)


def load_hulme_table() -> np.ndarray:
    """Hulme's (1982) heave table: columns ka, mu, lambda (see module docstring)."""
    text = resources.files("wecjax").joinpath("data/hulme_1982_hemisphere_heave.dat").read_text()
    return np.loadtxt(text.splitlines(), comments="#")


def _tail_exponent(omega: np.ndarray, b: np.ndarray, n_points: int = 3) -> float:
    """Exponent p of B ~ omega^-p fitted (least squares in log-log) to the last points."""
    om, bb = omega[-n_points:], b[-n_points:]
    p = -np.polyfit(np.log(om), np.log(bb), 1)[0]
    if not np.isfinite(p) or p <= 1.0:
        raise ValueError(f"damping tail does not decay fast enough (fitted exponent {p:.2f} <= 1)")
    return float(p)


def hemisphere(radius: float = 5.0, rho: float = 1025.0, g: float = 9.81) -> HydroCoefficients:
    """Heave coefficients of a floating hemisphere of ``radius`` [m] in deep water (Hulme 1982).

    ka = omega^2 a / g, A = mu (2/3) pi rho a^3, B = lambda (2/3) pi rho a^3 omega, and the
    Haskind relation for |F_exc|/zeta. A_inf uses Hulme's high-frequency limit mu = 0.5.
    """
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive number of metres, got {radius!r}")
    if not (np.isfinite(rho) and rho > 0) or not (np.isfinite(g) and g > 0):
        raise ValueError("rho and g must be positive")
    table = load_hulme_table()
    ka, mu, lam = table[:, 0], table[:, 1], table[:, 2]
    omega = np.sqrt(ka * g / radius)
    scale = 2.0 / 3.0 * np.pi * rho * radius**3
    added_mass = mu * scale
    damping = lam * scale * omega
    # Haskind; at omega = 0 (0/0) the long-wave limit |F|/zeta = rho g pi a^2 (hydrostatics).
    with np.errstate(divide="ignore", invalid="ignore"):
        excitation = np.sqrt(2.0 * rho * g**3 * damping / omega**3)
    excitation = np.where(omega > 0, excitation, rho * g * np.pi * radius**2)
    return HydroCoefficients(
        omega=omega,
        added_mass=added_mass,
        damping=damping,
        excitation=excitation,
        added_mass_inf=HULME_MU_INFINITY * scale,
        rho=rho,
        g=g,
        damping_tail_exponent=_tail_exponent(omega, damping),
    )


def _heave_slice(da, dof_dims):
    for dim in dof_dims:
        if dim in da.dims:
            names = [str(v) for v in da[dim].values]
            match = [n for n in names if n.lower() == "heave"]
            if not match:
                raise ValueError(f"the dataset's {dim} has no 'Heave' entry (it has {names})")
            da = da.sel({dim: match[0]})
    return da


def _complex(da) -> np.ndarray:
    """A Capytaine force as complex numpy: native complex, a compound (r, i) type as netCDF4
    reads native complex back, or Capytaine's 'complex' dimension with coordinates (re, im)."""
    if "complex" in da.dims:
        return da.sel(complex="re").values + 1j * da.sel(complex="im").values
    values = np.asarray(da.values)
    if values.dtype.names is not None:
        re, im = values.dtype.names[:2]
        return values[re] + 1j * values[im]
    return values.astype(complex)


def _listed(omega) -> str:
    return ", ".join(f"{w:.4g}" for w in np.asarray(omega, float))


def irregular_frequencies(omega, damping, excitation, *, spike: float = 0.5) -> np.ndarray:
    """A mask of the frequencies where BEM output is spoiled by irregular frequencies: the
    radiation damping is negative, or B or |F_exc| departs from the mean of its two neighbours by
    more than ``spike`` times the larger neighbour (and by more than 2 % of the table's largest
    value), as an isolated spike does and a smooth curve sampled finely enough does not.

    Irregular frequencies are a property of the boundary-integral method on a surface-piercing
    body: near them the damping and excitation spike or change sign. Capytaine removes them with
    a lid (``lid_mesh``); without one, drop the points this finds."""
    omega, damping, excitation = (np.asarray(a, float) for a in (omega, damping, excitation))
    bad = damping < 0
    for y in (damping, np.abs(excitation)):
        mean = 0.5 * (y[:-2] + y[2:])
        side = np.maximum(np.abs(y[:-2]), np.abs(y[2:]))
        jump = np.abs(y[1:-1] - mean)
        bad[1:-1] |= (jump > spike * side) & (jump > 0.02 * np.max(np.abs(y)))
    return bad


def from_capytaine(path_or_dataset, *, wave_direction: float = 0.0, drop_frequencies=None, max_frequency: float | None = None) -> HydroCoefficients:
    """Heave coefficients from a Capytaine dataset (a netCDF path or an ``xarray.Dataset``).

    Reads ``added_mass``, ``radiation_damping`` and the excitation, either ``excitation_force``
    or ``Froude_Krylov_force + diffraction_force`` (Capytaine's names), on the ``omega``
    coordinate, for the ``Heave`` degree of freedom. Complex values may be stored natively or
    with Capytaine's ``complex`` = (re, im) dimension. ``rho`` and ``g`` are read from the
    dataset when present. A_inf is taken from an ``added_mass`` entry at omega = inf if there
    is one, else from the highest frequency (then supply frequencies high enough for A to have
    levelled off).

    ``drop_frequencies``: None (keep every frequency; negative damping is then an error naming
    them), "irregular" (drop the points :func:`irregular_frequencies` finds, with a warning
    naming them) or a list of frequencies [rad/s] to drop (each the nearest one in the table).
    ``max_frequency`` [rad/s]: drop everything above it. Check the radiation fit afterwards
    (``fit_state_space(hydro, order).summary()``; ``wecjax config --body`` prints it).
    """
    import xarray as xr

    ds = path_or_dataset if isinstance(path_or_dataset, xr.Dataset) else xr.open_dataset(path_or_dataset)
    if "omega" not in ds.coords:
        raise ValueError("the Capytaine dataset has no 'omega' coordinate")
    for name in ("added_mass", "radiation_damping"):
        if name not in ds:
            raise ValueError(f"the Capytaine dataset has no '{name}' variable")
    ds = ds.sortby("omega")
    a = _heave_slice(ds["added_mass"], ("radiating_dof", "influenced_dof"))
    b = _heave_slice(ds["radiation_damping"], ("radiating_dof", "influenced_dof"))
    if "excitation_force" in ds:
        parts = ["excitation_force"]
    elif "Froude_Krylov_force" in ds and "diffraction_force" in ds:
        parts = ["Froude_Krylov_force", "diffraction_force"]
    else:
        raise ValueError("the Capytaine dataset has no excitation (excitation_force, or Froude_Krylov_force and diffraction_force)")

    def heave_force(name):
        f = _heave_slice(ds[name], ("influenced_dof",))
        if "wave_direction" in f.dims:
            f = f.sel(wave_direction=wave_direction, method="nearest")
        return _complex(f)

    omega = np.asarray(ds["omega"].values, dtype=float)
    a_v, b_v = np.asarray(a.values, float), np.asarray(b.values, float)
    f_v = np.abs(sum(heave_force(name) for name in parts))
    finite = np.isfinite(omega) & (omega > 0)
    a_inf = float(a_v[~finite][0]) if np.any(np.isinf(omega)) else float(a_v[finite][-1])
    rho = float(ds["rho"].values) if "rho" in ds else 1025.0
    g = float(ds["g"].values) if "g" in ds else 9.81
    f_v = np.reshape(f_v, omega.shape)
    keep = finite.copy()
    if max_frequency is not None:
        keep &= omega <= max_frequency
    if isinstance(drop_frequencies, str):
        if drop_frequencies != "irregular":
            raise ValueError(f"drop_frequencies must be 'irregular', a list of frequencies or None, got {drop_frequencies!r}")
        bad = np.zeros_like(keep)
        bad[keep] = irregular_frequencies(omega[keep], b_v[keep], f_v[keep])
        if np.any(bad):
            import warnings

            warnings.warn(f"dropped {int(bad.sum())} irregular frequencies: omega = {_listed(omega[bad])} rad/s", stacklevel=2)
        keep &= ~bad
    elif drop_frequencies is not None:
        for w in np.atleast_1d(np.asarray(drop_frequencies, float)):
            keep[np.flatnonzero(finite)[np.argmin(np.abs(omega[finite] - w))]] = False
    om, bv = omega[keep], b_v[keep]
    return HydroCoefficients(
        omega=om,
        added_mass=a_v[keep],
        damping=bv,
        excitation=f_v[keep],
        added_mass_inf=a_inf,
        rho=rho,
        g=g,
        damping_tail_exponent=_tail_exponent(om, np.maximum(bv, 1e-300)),
    )


def capytaine_mass_and_stiffness(path_or_dataset) -> tuple[float | None, float | None]:
    """The heave mass [kg] and hydrostatic stiffness [N/m] of a Capytaine dataset, from its
    ``inertia_matrix`` and ``hydrostatic_stiffness`` variables (None where absent)."""
    import xarray as xr

    ds = path_or_dataset if isinstance(path_or_dataset, xr.Dataset) else xr.open_dataset(path_or_dataset)
    out = []
    for name in ("inertia_matrix", "hydrostatic_stiffness"):
        if name not in ds:
            out.append(None)
            continue
        da = ds[name]
        for dim in da.dims:
            if da.sizes[dim] > 1 and "Heave" in np.asarray(da[dim].values).tolist():
                da = da.sel({dim: "Heave"})
        out.append(float(np.squeeze(da.values)))
    return out[0], out[1]
