"""Hemisphere coefficients (Hulme 1982) and the Capytaine loader."""

import numpy as np
import pytest
import xarray as xr

import wecjax


def test_hemisphere_scaling_matches_paper_body(hydro):
    # The paper's sphere (r = 5 m): A_inf = 1.35e5 kg, "half the mass" of 2.7e5 kg.
    assert hydro.added_mass_inf == pytest.approx(1.35e5, rel=0.01)
    # Long-wave limit of the excitation is the hydrostatic stiffness rho g pi r^2 ~ 7.9e5 N/m.
    assert hydro.excitation[0] == pytest.approx(7.9e5, rel=0.01)


def test_haskind_tends_to_the_long_wave_limit(hydro):
    # Haskind |F|/zeta = sqrt(2 rho g^3 B / omega^3) at the smallest nonzero ka must approach
    # the independent Froude-Krylov limit rho g pi a^2 from below, and decrease with omega.
    assert hydro.excitation[1] < hydro.excitation[0]
    assert hydro.excitation[1] == pytest.approx(hydro.excitation[0], rel=0.10)
    assert np.all(np.diff(hydro.excitation) < 0)


def test_radius_scaling():
    # Froude scaling: A ~ a^3 at equal ka, omega ~ a^-1/2.
    h1, h2 = wecjax.hemisphere(1.0), wecjax.hemisphere(2.0)
    np.testing.assert_allclose(h2.added_mass, 8.0 * h1.added_mass)
    np.testing.assert_allclose(h2.omega, h1.omega / np.sqrt(2.0))


def test_bad_radius_raises():
    with pytest.raises(ValueError, match="radius"):
        wecjax.hemisphere(-1.0)


def _capytaine_like(hydro, split_complex):
    """A dataset laid out as Capytaine writes one (heave rows among other dofs)."""
    om = hydro.omega[1:]
    dofs = ["Surge", "Heave"]
    am = np.zeros((om.size, 2, 2))
    rd = np.zeros((om.size, 2, 2))
    am[:, 1, 1] = hydro.added_mass[1:]
    rd[:, 1, 1] = hydro.damping[1:]
    phase = np.exp(1j * 0.3 * om)
    fk = 0.6 * hydro.excitation[1:] * phase
    df = 0.4 * hydro.excitation[1:] * phase
    force = np.zeros((om.size, 1, 2), complex)
    coords = {"omega": om, "radiating_dof": dofs, "influenced_dof": dofs, "wave_direction": [0.0]}
    ds = xr.Dataset(
        {
            "added_mass": (("omega", "radiating_dof", "influenced_dof"), am),
            "radiation_damping": (("omega", "radiating_dof", "influenced_dof"), rd),
        },
        coords=coords,
    )
    for name, values in (("Froude_Krylov_force", fk), ("diffraction_force", df)):
        f = force.copy()
        f[:, 0, 1] = values
        da = xr.DataArray(f, dims=("omega", "wave_direction", "influenced_dof"), coords={k: coords[k] for k in ("omega", "wave_direction", "influenced_dof")})
        if split_complex:
            da = xr.concat([da.real, da.imag], dim=xr.DataArray(["re", "im"], dims="complex", name="complex"))
        ds[name] = da
    ds["rho"] = 1025.0
    ds["g"] = 9.81
    return ds


# split_complex=False writes capytaine's dataset as it is returned, complex variables and all
# (h5netcdf's invalid_netcdf=True); h5netcdf warns that such a file is not NetCDF-4, which is
# the case being tested.
@pytest.mark.filterwarnings("ignore:You are writing invalid netcdf features:UserWarning")
@pytest.mark.parametrize("split_complex", [True, False])
def test_capytaine_round_trip(hydro, tmp_path, split_complex):
    ds = _capytaine_like(hydro, split_complex)
    path = tmp_path / "body.nc"
    ds.to_netcdf(path, engine="h5netcdf", invalid_netcdf=not split_complex)
    loaded = wecjax.from_capytaine(path)
    np.testing.assert_allclose(loaded.omega, hydro.omega[1:])
    np.testing.assert_allclose(loaded.added_mass, hydro.added_mass[1:])
    np.testing.assert_allclose(loaded.damping, hydro.damping[1:])
    np.testing.assert_allclose(loaded.excitation, hydro.excitation[1:], rtol=1e-12)


def test_capytaine_missing_variable_is_reported(hydro):
    ds = _capytaine_like(hydro, True).drop_vars("radiation_damping")
    with pytest.raises(ValueError, match="radiation_damping"):
        wecjax.from_capytaine(ds)


def test_a_capytaine_body_drives_the_simulator(params, hydro, tmp_path):
    # Bring-your-own-body path: Capytaine file -> HydroCoefficients -> Body -> simulate. With
    # the hemisphere's own coefficients written in Capytaine's layout (plus omega = 0 omitted),
    # the response to a regular wave must match the built-in body's.
    import equinox as eqx
    import jax.numpy as jnp

    from helpers import regular

    ds = _capytaine_like(hydro, True)
    ds.to_netcdf(tmp_path / "body.nc", engine="h5netcdf")
    loaded = wecjax.from_capytaine(tmp_path / "body.nc")
    body = wecjax.make_body(loaded, mass=2.7e5, hydrostatic_stiffness=float(params.body.hydrostatic_stiffness), added_mass_inf=1.35e5)
    p2 = eqx.tree_at(lambda q: q.body, params, body)
    omega, t1 = 0.9, 120.0
    model = wecjax.LinearDamper(damping=3e5)
    x1 = wecjax.simulate(params, regular(params, omega, t1), t1=t1, model=model, save_dt=0.1).raise_for_status().state("X")
    x2 = wecjax.simulate(p2, regular(p2, omega, t1), t1=t1, model=model, save_dt=0.1).raise_for_status().state("X")
    assert float(jnp.max(jnp.abs(x2 - x1))) < 0.01 * float(jnp.max(jnp.abs(x1)))
