"""Hemisphere coefficients (Hulme 1982) and the Capytaine loader."""

import json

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


@pytest.mark.slow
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


def _with_irregular_frequencies(hydro):
    """The hemisphere in Capytaine's layout with two BEM irregular-frequency artefacts: negative
    damping at one frequency and an isolated spike of damping and excitation at another."""
    ds = _capytaine_like(hydro, True)
    om = ds["omega"].values
    i, j = int(np.argmin(np.abs(om - 3.5))), int(np.argmin(np.abs(om - 4.0)))
    rd = ds["radiation_damping"].values.copy()
    rd[i, 1, 1] = -0.3 * rd[i, 1, 1]
    rd[j, 1, 1] = 4.0 * rd[j, 1, 1]
    ds["radiation_damping"] = (ds["radiation_damping"].dims, rd)
    return ds, om[[i, j]]


def test_irregular_frequencies_are_named_and_can_be_dropped(hydro):
    ds, bad = _with_irregular_frequencies(hydro)
    with pytest.raises(ValueError, match=f"negative at omega = {bad[0]:.4g} rad/s"):
        wecjax.from_capytaine(ds)
    with pytest.warns(UserWarning, match="dropped 2 irregular frequencies") as caught:
        cleaned = wecjax.from_capytaine(ds, drop_frequencies="irregular")
    assert all(f"{w:.4g}" in str(caught[0].message) for w in bad)
    keep = ~np.isin(hydro.omega[1:], bad)
    np.testing.assert_array_equal(cleaned.omega, hydro.omega[1:][keep])
    np.testing.assert_allclose(cleaned.damping, hydro.damping[1:][keep])
    by_hand = wecjax.from_capytaine(ds, drop_frequencies=tuple(bad))
    np.testing.assert_array_equal(by_hand.omega, cleaned.omega)
    assert wecjax.from_capytaine(ds, max_frequency=3.4).omega.max() <= 3.4


def test_a_smooth_table_has_no_irregular_frequencies(hydro):
    assert not np.any(wecjax.hydro.irregular_frequencies(hydro.omega, hydro.damping, hydro.excitation))


def test_the_commands_take_your_own_body(hydro, tmp_path, capsys):
    from wecjax.cli import main

    ds, bad = _with_irregular_frequencies(hydro)
    path = tmp_path / "buoy.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    assert main(["config", "--body", str(path), "--json"]) == 2  # negative damping: named, with the way out
    assert "drop_frequencies" in capsys.readouterr().err
    assert main(["config", "--body", str(path), "--drop-frequencies", "irregular", "--json"]) == 2  # no mass in the file
    assert "body.mass" in capsys.readouterr().err
    dofs = ["Surge", "Heave"]
    ds["inertia_matrix"] = (("influenced_dof", "radiating_dof"), np.diag([1.0, 3.0e5]))
    ds["hydrostatic_stiffness"] = (("influenced_dof", "radiating_dof"), np.diag([0.0, 8.0e5]))
    ds = ds.assign_coords(influenced_dof=dofs, radiating_dof=dofs)
    ds.to_netcdf(path, engine="h5netcdf")
    assert main(["config", "--body", str(path), "--drop-frequencies", "irregular", "--json"]) == 0
    out = capsys.readouterr()
    table = json.loads(out.out)
    assert table["body.mass"]["value"] == 3.0e5 and table["body.hydrostatic_stiffness"]["value"] == 8.0e5
    assert str(path) in table["body.mass"]["source"]
    assert table["body.radiation.damping_max_rel_error"]["value"] < 0.2  # the fit's quality is reported
    assert "irregular frequencies" in out.err
