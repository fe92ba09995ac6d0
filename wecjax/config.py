"""The reference configuration: the paper's machine with every value it leaves out chosen.

``reference_config()`` builds it; every keyword changes one design value. The table
:data:`REFERENCE_SOURCES` says where each number comes from (the paper, a public source, or
a calibration, which ``experiments/calibration.py`` shows). ``to_dict``/``from_dict`` give the
flat, unit-annotated form that ``wecjax config --json`` prints and TOML files override.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .hydro import hemisphere
from .presets import PRESETS, preset
from .params import WEC, Accumulator, Body, CheckValve, Cylinder, EndStop, Friction, MotorGenerator, Oil, ParameterError, validate
from .radiation import RadiationFit, fit_state_space

__all__ = [
    "reference_config",
    "cylinder_variant",
    "resize_cylinder",
    "make_body",
    "reference_radiation_fit",
    "REFERENCE_SOURCES",
    "to_dict",
    "from_dict",
    "PAPER",
    "PAPER_TABLE1",
    "PRESETS",
    "preset",
    "BodyFile",
]

# Numbers the paper states (Yang, Hals & Moan 2010).
PAPER = {
    "radius": 5.0,  # m, Section 3
    "mass": 2.7e5,  # kg
    "added_mass_inf": 1.35e5,  # kg
    "hydrostatic_stiffness": 7.9e5,  # N/m, "S ~ 7.9e5"
    "area_ratio": 0.75,
    "bulk_modulus": 1.4e9,  # Pa, Section 2 and Fig. 5; Table 1 needs 1.0e9 (docs/theory.md, Parameters)
    "table1_bulk_modulus": 1.0e9,  # Pa: the value that reproduces every digit of Table 1
    "volume": 0.1005,  # m^3, printed; D = 0.16 m at L = 2.5 m gives 0.100531
    "half_length": 2.5,  # m (D = 0.16 m)
}

# The paper's Table 1 as printed: L [m] -> (D [m], X_min [m], K_min [1e7 N/m], omega_min [rad/s]).
PAPER_TABLE1 = {
    1.0: (0.2530, -0.0718, 8.7513, 14.77),
    1.5: (0.2066, -0.1077, 3.8895, 9.90),
    2.0: (0.1789, -0.1436, 2.1878, 7.48),
    2.5: (0.1600, -0.1795, 1.4002, 6.04),
    3.0: (0.1461, -0.2154, 0.9724, 5.10),
    3.5: (0.1352, -0.2513, 0.7144, 4.43),
    4.0: (0.1265, -0.2872, 0.5470, 3.93),
}

RHO_SEAWATER = 1025.0  # kg/m^3
REFERENCE_VOLUME = 2 * math.pi * 0.08**2 * PAPER["half_length"]  # m^3: D = 0.16 m, L = 2.5 m
GRAVITY = 9.81  # m/s^2

# (value, unit, source) for every parameter of the reference machine; keys are
# dotted paths into WEC. "calibrated" entries are set so that the paper's qualitative
# behaviour holds (experiments/calibration.py prints the evidence).
REFERENCE_SOURCES: dict[str, tuple[float, str, str]] = {
    "body.mass": (2.7e5, "kg", "paper, Section 3"),
    "body.added_mass_inf": (1.35e5, "kg", "paper, Section 3 (Hulme's mu_inf = 0.5 gives 1.342e5)"),
    "body.hydrostatic_stiffness": (RHO_SEAWATER * GRAVITY * math.pi * 25.0, "N/m", "rho g pi r^2 with rho = 1025, r = 5 (paper: ~7.9e5)"),
    "cylinder.half_length": (PAPER["half_length"], "m", "paper, reference cylinder"),
    "cylinder.volume": (
        REFERENCE_VOLUME,
        "m^3",
        "paper: D = 0.16 m at L = 2.5 m, V = 2 A_p L = 0.100531 (printed rounded as 0.1005; Table 1 needs the unrounded value)",
    ),
    "cylinder.area_ratio": (0.75, "-", "paper, Fig. 5"),
    "oil.density": (850.0, "kg/m^3", "WEC-Sim RM3 hydraulic PTO example; mineral oil VG32-46"),
    "oil.kinematic_viscosity": (4e-5, "m^2/s", "VG32-46 oil at ~40 C (3-5e-5)"),
    "oil.bulk_modulus": (1.4e9, "Pa", "paper, Section 2 and Fig. 5 (Table 1 alone needs 1.0e9; docs/theory.md, Parameters)"),
    "oil.air_fraction": (0.0, "-", "air-free oil, as the paper (docs/hfo.md measures entrained air)"),
    "oil.air_polytropic_index": (1.4, "-", "adiabatic air bubbles (used only with oil.air_fraction > 0)"),
    "valve.diameter": (0.05, "m", "chosen: pressure drop ~0.2 MPa at the peak flow 0.04 m^3/s"),
    "valve.discharge_coefficient": (0.7, "-", "Simscape orifice default"),
    "valve.transition_reynolds": (100.0, "-", "chosen (Simscape critical Re ~ 12; Borutzky et al. use 10-100)"),
    "hp.precharge_pressure": (6e6, "Pa", "chosen: below the lowest HP operating pressure (~7 MPa at Hs = 1.5 m), so the accumulator never empties"),
    "hp.gas_volume": (3.0, "m^3", "chosen (WEC-Sim RM3: 8.5 m^3 for a larger machine)"),
    "hp.gamma": (1.4, "-", "paper, eq. 16"),
    "hp.initial_pressure": (18e6, "Pa", "calibrated: the mean HP pressure at Hs = 4.25 m, Tp = 9.5 s (start near the operating point)"),
    "lp.precharge_pressure": (0.4e6, "Pa", "chosen: keeps the suction side above cavitation"),
    "lp.gas_volume": (3.0, "m^3", "chosen, as HP"),
    "lp.gamma": (1.4, "-", "paper, eq. 16"),
    "lp.initial_pressure": (0.5e6, "Pa", "chosen"),
    "motor.displacement": (1e-4, "m^3/rad", "chosen (~630 cm^3/rev)"),
    "motor.inertia": (5.0, "kg m^2", "chosen (WEC-Sim RM3: 20 kg m^2)"),
    "motor.generator_damping": (
        20.0,
        "N m s/rad",
        "calibrated: mean cylinder pressure ~7-8 MPa at Hs = 1.5 m (Fig. 17) and blocked periods at Hs = 4.25 m (Fig. 7)",
    ),
    "motor.torque_loss": (20.0, "N m", "chosen: ~2 % of the rated torque D_m Delta P"),
    "motor.loss_speed": (1.0, "rad/s", "numerical regularisation of the loss torque's sign"),
    "friction.viscous": (1e3, "N s/m", "chosen: seal viscous friction"),
    "friction.coulomb": (1e3, "N", "chosen: ~1 kN seal friction for a 0.16 m bore"),
    "friction.stribeck": (5e2, "N", "chosen"),
    "friction.stribeck_velocity": (0.02, "m/s", "chosen"),
    "friction.sign_velocity": (1e-3, "m/s", "numerical regularisation of sgn(V)"),
    "end_stop.x_end": (2.0, "m", "chosen: L - 0.5 m"),
    "end_stop.c_end": (10.0, "1/m", "calibrated: the force grows e-fold every 0.1 m"),
    "end_stop.d_end": (5e5, "N s/m", "calibrated: keeps |X| <= L - 0.15 m at Hs = 4.25 m (2e5 let it reach L - 0.07 m)"),
    "gravity": (GRAVITY, "m/s^2", "standard"),
}


@functools.lru_cache(maxsize=8)
def reference_radiation_fit(radius: float = 5.0, order: int = 6) -> RadiationFit:
    """The radiation state-space fit of the floating hemisphere (cached)."""
    return fit_state_space(hemisphere(radius, rho=RHO_SEAWATER, g=GRAVITY), order)


def make_body(
    hydro, mass: float, hydrostatic_stiffness: float, *, order: int = 6, added_mass_inf: float | None = None, fit: RadiationFit | None = None
) -> Body:
    """A :class:`~wecjax.params.Body` from any heave coefficients (e.g. :func:`wecjax.from_capytaine`).

    Fits the radiation state space of ``order`` to hydro's damping (or uses ``fit``);
    ``added_mass_inf`` defaults to hydro's. Check ``fit_state_space(hydro, order).summary()``
    for the fit quality.
    """
    ss = (fit_state_space(hydro, order) if fit is None else fit).ss
    return Body(
        mass=mass,
        added_mass_inf=hydro.added_mass_inf if added_mass_inf is None else added_mass_inf,
        hydrostatic_stiffness=hydrostatic_stiffness,
        radiation=type(ss)(A=jnp.asarray(ss.A), B=jnp.asarray(ss.B), C=jnp.asarray(ss.C)),
        excitation_omega=jnp.asarray(hydro.omega),
        excitation_gain=jnp.asarray(hydro.excitation),
    )


@dataclasses.dataclass(frozen=True)
class BodyFile:
    """Your own buoy: a Capytaine dataset (netCDF) and how to read it (see
    :func:`wecjax.hydro.from_capytaine`: ``drop_frequencies`` None, "irregular" or a tuple of
    frequencies [rad/s]; ``max_frequency`` [rad/s]). Its mass and hydrostatic stiffness come from
    the dataset's ``inertia_matrix`` and ``hydrostatic_stiffness`` where present; otherwise
    ``body.mass`` and ``body.hydrostatic_stiffness`` must be given as overrides."""

    path: str
    drop_frequencies: str | tuple | None = None
    max_frequency: float | None = None

    def hydro(self):
        path = Path(self.path).resolve()
        stat = path.stat()  # in the cache key, so that a rewritten file is read again
        return _capytaine(str(path), stat.st_mtime_ns, stat.st_size, self.drop_frequencies, self.max_frequency)

    def mass_and_stiffness(self):
        from .hydro import capytaine_mass_and_stiffness

        return capytaine_mass_and_stiffness(str(self.path))

    def digest(self) -> str:
        """sha256 of the file's bytes (a study's fingerprint holds it, not just the path)."""
        import hashlib

        return hashlib.sha256(Path(self.path).read_bytes()).hexdigest()


@functools.lru_cache(maxsize=8)
def _capytaine(path: str, mtime_ns: int, size: int, drop, max_frequency):
    from .hydro import from_capytaine

    return from_capytaine(path, drop_frequencies=drop, max_frequency=max_frequency)


def reference_config(
    *,
    half_length: float = PAPER["half_length"],
    volume: float = REFERENCE_VOLUME,
    radiation_order: int = 6,
    end_stop_margin: float = 0.5,
    body: BodyFile | None = None,
    overrides: Mapping[str, float] | None = None,
) -> WEC:
    """The reference WEC. ``half_length``/``volume`` choose the cylinder (piston area follows);
    the end stop sits ``end_stop_margin`` [m] inside the cylinder end (x_end = L - margin).
    ``body``: a :class:`BodyFile` for your own buoy instead of the paper's hemisphere (its
    radiation fitted at ``radiation_order``; A_inf, the mass and the stiffness from the file).
    ``overrides`` set any parameter by its dotted path (the spelling of ``wecjax config``,
    ``--set`` and TOML), e.g. ``reference_config(overrides={"motor.generator_damping": 4.0})``;
    ``cylinder.half_length`` and ``cylinder.volume`` there are the two arguments of that name.
    """
    overrides = dict(overrides or {})
    # The cylinder's size by its paths too, with the end stop following as for the arguments.
    half_length = overrides.pop("cylinder.half_length", half_length)
    volume = overrides.pop("cylinder.volume", volume)
    flat = {k: v[0] for k, v in REFERENCE_SOURCES.items()}
    if body is None:
        fit = reference_radiation_fit(5.0, radiation_order)
        hydro = hemisphere(5.0, rho=RHO_SEAWATER, g=GRAVITY)
    else:
        hydro = body.hydro()
        fit = fit_state_space(hydro, radiation_order)
        flat["body.added_mass_inf"] = hydro.added_mass_inf
        mass, stiffness = body.mass_and_stiffness()
        for path, value in (("body.mass", mass), ("body.hydrostatic_stiffness", stiffness)):
            given = path in overrides
            if value is None and not given:
                raise ParameterError(
                    f"{body.path} has no {'inertia_matrix' if path == 'body.mass' else 'hydrostatic_stiffness'}: give {path} (e.g. --set {path}=...)"
                )
            if value is not None:
                flat[path] = value
    flat["cylinder.half_length"] = half_length
    flat["cylinder.volume"] = volume
    flat["end_stop.x_end"] = half_length - end_stop_margin
    if half_length <= end_stop_margin and "end_stop.x_end" not in overrides:
        raise ParameterError(
            f"cylinder.half_length = {half_length} m leaves no room for the end stop, which sits end_stop_margin = "
            f"{end_stop_margin} m inside the cylinder end (end_stop.x_end = L - {end_stop_margin} = "
            f"{half_length - end_stop_margin:.3g} m): use a half length above {end_stop_margin} m or set end_stop.x_end"
        )
    _apply(flat, overrides)
    body = make_body(hydro, flat["body.mass"], flat["body.hydrostatic_stiffness"], added_mass_inf=flat["body.added_mass_inf"], fit=fit)
    return validate(from_dict(flat, body=body))


def from_dict(flat: dict, *, body: Body) -> WEC:
    """Build a WEC from the flat {dotted path: value} form; the body comes whole (its
    radiation and excitation tables are arrays, not flat values)."""

    def group(prefix):
        return {k.split(".", 1)[1]: v for k, v in flat.items() if k.startswith(prefix + ".")}

    return WEC(
        body=body,
        cylinder=Cylinder(**group("cylinder")),
        oil=Oil(**group("oil")),
        valve=CheckValve(**group("valve")),
        hp=Accumulator(**group("hp")),
        lp=Accumulator(**group("lp")),
        motor=MotorGenerator(**group("motor")),
        friction=Friction(**group("friction")),
        end_stop=EndStop(**group("end_stop")),
        gravity=flat["gravity"],
    )


def to_dict(params: WEC) -> dict[str, dict]:
    """Every scalar parameter as {path: {"value", "unit", "source"}}, plus derived values."""
    out = {}
    for path, (_, unit, source) in REFERENCE_SOURCES.items():
        obj = params
        for part in path.split("."):
            obj = getattr(obj, part)
        out[path] = {"value": float(np.asarray(obj)), "unit": unit, "source": source}
    cyl = params.cylinder
    out["cylinder.piston_area"] = {"value": float(cyl.piston_area), "unit": "m^2", "source": "derived: V / (2 L)"}
    out["cylinder.diameter"] = {"value": float(cyl.diameter), "unit": "m", "source": "derived: sqrt(4 A_p / pi)"}
    out["body.radiation.order"] = {"value": params.body.radiation.order, "unit": "-", "source": "paper: 6th order"}
    return out


def resize_cylinder(params: WEC, half_length, volume, *, keep: str | None = "force", end_stop_margin: float = 0.5) -> WEC:
    """``params`` with another cylinder (L, V), the machine adapted the way a designer would.

    Pure JAX (``half_length`` and ``volume`` may be traced), so gradients flow through the
    adaptation. The end stop follows the cylinder (x_end = L - ``end_stop_margin``). The
    generator is a linear resistance, so the HP pressure settles where the motor flow
    D_m omega_m = D_m^2 Delta_P / R_g equals the pumped flow, which is proportional to the
    piston area A_p. With D_m fixed and r = A_p(params) / A_p(new):

    * ``keep="force"`` (Figs. 17-18, after Falcao's fixed optimum machinery force F_m,opt):
      F_m ~ A_p Delta_P constant needs Delta_P ~ 1/A_p, so R_g -> R_g r^2; the HP pre-charge
      and initial pressure scale like Delta_P, by r.
    * ``keep="pressure"`` (Figs. 9-12, "the same pressure input"): Delta_P constant needs
      R_g -> R_g r; pressures unchanged.
    * ``keep=None``: nothing else changes.
    """
    if keep not in ("force", "pressure", None):
        raise ValueError(f"keep must be 'force', 'pressure' or None, got {keep!r}")
    ratio = params.cylinder.piston_area / (volume / (2.0 * half_length))
    p = eqx.tree_at(lambda q: (q.cylinder.half_length, q.cylinder.volume, q.end_stop.x_end), params, (half_length, volume, half_length - end_stop_margin))
    if keep == "force":
        p = eqx.tree_at(
            lambda q: (q.motor.generator_damping, q.hp.precharge_pressure, q.hp.initial_pressure),
            p,
            (p.motor.generator_damping * ratio**2, p.hp.precharge_pressure * ratio, p.hp.initial_pressure * ratio),
        )
    elif keep == "pressure":
        p = eqx.tree_at(lambda q: q.motor.generator_damping, p, p.motor.generator_damping * ratio)
    return p


def cylinder_variant(half_length: float, volume: float = REFERENCE_VOLUME, *, keep: str | None = "force", overrides: Mapping[str, float] | None = None) -> WEC:
    """The reference machine with another cylinder, adapted as :func:`resize_cylinder` says.

    ``overrides`` ({dotted path: value}, as in :func:`reference_config`) are applied after the
    adaptation and replace what it set.
    """
    ref = reference_config()
    p = resize_cylinder(ref, half_length, volume, keep=keep)
    flat = {k: v["value"] for k, v in to_dict(p).items() if k in REFERENCE_SOURCES}
    _apply(flat, dict(overrides or {}))
    return validate(from_dict(flat, body=p.body))


def _apply(flat: dict, overrides: dict):
    """Set ``overrides`` ({dotted path: value}) in ``flat``; an unknown path is a KeyError that
    lists the known ones."""
    for path, value in overrides.items():
        if path not in flat:
            raise KeyError(f"unknown parameter {path!r}; known: {sorted(flat)}")
        flat[path] = value
