"""Site studies: sea-state files, NDBC spectra, measured-spectrum seas and the occurrence-weighted wear."""

import gzip
import json
import math
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest
from scipy import integrate, special

from wecjax import montecarlo as mc, ndbc, seastates, site
from wecjax.cli import main
from wecjax.fused import presets
from wecjax.waves import MeasuredSea, SeaState, realize

DATA = Path(__file__).resolve().parent / "data" / "site"  # unedited copies of real files (see its README)
NDBC_FILE = DATA / "ndbc_41010w2019part.txt.gz"
PACWAVE = DATA / "pacwave_cluster_32.csv"
TINY = dict(realizations=2, duration=60.0, t_start=30.0, chunk=30.0)  # one compile shared by every site test
# ... when they run on one pytest-xdist worker (--dist loadgroup), where the traced and compiled
# program stays in memory: spread over both, each worker traced and compiled it again.
_TINY_SITE = pytest.mark.xdist_group("tiny_site")


def test_bretschneider_te_over_tp_matches_its_closed_form():
    # m_-1 / m0 of S ~ w^-5 exp(-5/4 (wp/w)^4) is Gamma(5/4) (5/4)^(-1/4) / wp, times 2 pi for Te.
    assert seastates.te_over_tp("bretschneider") == pytest.approx(special.gamma(1.25) * 1.25**-0.25, rel=1e-7)
    assert seastates.te_over_tp("jonswap", gamma=1.0) == pytest.approx(seastates.te_over_tp("bretschneider"), rel=1e-3)
    assert 0.88 < seastates.te_over_tp("jonswap", gamma=3.3) < 0.92  # narrower peak, Te closer to Tp


def test_hm0_and_te_of_a_sampled_spectrum_against_quadrature():
    hs, tp = 2.0, 10.0
    f = np.linspace(0.02, 1.5, 3000)
    s_f = 2 * np.pi * np.asarray(SeaState(hs=hs, tp=tp).density(2 * np.pi * f))  # S(f) = 2 pi S(omega)
    m0 = integrate.quad(lambda x: 2 * np.pi * float(SeaState(hs=hs, tp=tp).density(2 * np.pi * x)), 0.0, np.inf, limit=200)[0]
    m_1 = integrate.quad(lambda x: 2 * np.pi * float(SeaState(hs=hs, tp=tp).density(2 * np.pi * x)) / x, 1e-6, np.inf, limit=200)[0]
    assert seastates.hm0(f, s_f) == pytest.approx(4 * math.sqrt(m0), rel=1e-3)
    assert seastates.hm0(f, s_f) == pytest.approx(hs, rel=1e-3)  # Bretschneider's m0 is Hs^2/16 exactly
    assert seastates.energy_period(f, s_f) == pytest.approx(m_1 / m0, rel=2e-3)


def test_band_widths_follow_mhkit_on_uneven_bands():
    f = np.array([0.02, 0.0325, 0.0375, 0.05])
    s = np.array([1.0, 2.0, 3.0, 4.0])
    # By hand: widths 0.0125 (the first takes the second's), 0.0125, 0.005, 0.0125.
    assert seastates.spectral_moment(f, s, 0) == pytest.approx(1 * 0.0125 + 2 * 0.0125 + 3 * 0.005 + 4 * 0.0125)


def test_the_real_ndbc_file_reads_gzipped_and_plain(tmp_path):
    record = ndbc.read_swden(NDBC_FILE)
    assert record.density.shape == (99, 47) and record.skipped == 0
    assert record.frequencies[0] == 0.02 and record.frequencies[-1] == pytest.approx(0.485)
    assert str(record.times[0]) == "2019-02-06T00:40"
    plain = tmp_path / "41010w2019.txt"
    plain.write_bytes(gzip.decompress(NDBC_FILE.read_bytes()))
    again = ndbc.read_swden(plain)
    np.testing.assert_array_equal(again.density, record.density)
    # Hm0 of the first hour by the band rule, written out by hand from the file's first row.
    f, s = record.frequencies, record.density[0]
    widths = [f[1] - f[0]] + [f[i] - f[i - 1] for i in range(1, len(f))]
    assert record.hm0[0] == pytest.approx(4 * math.sqrt(sum(si * wi for si, wi in zip(s, widths))), rel=1e-12)


def test_missing_values_are_skipped_and_counted_and_the_old_layout_reads(tmp_path):
    lines = gzip.decompress(NDBC_FILE.read_bytes()).decode().splitlines()
    header, rows = lines[0].split(), lines[1:]
    # The pre-2007 layout: two-digit years, no minutes, 38 bands (here the first 38 of the file's).
    old = ["YY MM DD hh " + " ".join(header[5 : 5 + 38])]
    for row in rows[:5]:
        cells = row.split()
        old.append(" ".join([cells[0][2:], *cells[1:4], *cells[5 : 5 + 38]]))
    cells = old[3].split()
    cells[10] = "999.00"
    old[3] = " ".join(cells)
    path = tmp_path / "old.txt"
    path.write_text("\n".join(old) + "\n")
    record = ndbc.read_swden(path)
    assert record.frequencies.size == 38 and record.density.shape == (4, 38) and record.skipped == 1
    assert str(record.times[0]) == "1919-02-06T00:00"  # a two-digit year is 19YY, as NDBC's old files mean it


@pytest.mark.parametrize(
    "text, where",
    [
        ("#YY  MM DD hh mm  .02  .03\n2019 02 06 00 40 1.0\n", "line 2"),
        ("#YY  MM DD hh mm  .02  .03\n2019 02 06 00 40 1.0 x\n", "line 2"),
        ("Hm0,Te\n1,2\n", "line 1"),
    ],
)
def test_a_malformed_ndbc_file_names_the_line(text, where, tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(seastates.SiteDataError, match=where):
        ndbc.read_swden(path)


def test_ndbc_binning_keeps_the_measured_shape_and_counts_hours():
    record = ndbc.read_swden(NDBC_FILE)
    states = ndbc.bin_spectra(record)
    assert np.sum(states.hours) == 99 and states.weights.sum() == pytest.approx(1.0)
    ih, it = np.floor(record.hm0 / 0.5), np.floor(record.te / 1.0)
    assert len(states) == len(set(zip(ih, it)))  # one sea state per occupied 0.5 m x 1 s bin
    big = int(np.argmax(states.hours))
    sea = states.sea(big)
    assert isinstance(sea, MeasuredSea)
    # The sea's S(omega) at the bands is the bin's mean S(f) / (2 pi): its shape, as measured.
    np.testing.assert_allclose(np.asarray(sea.density(2 * np.pi * record.frequencies)) * 2 * np.pi, states.spectra[big], rtol=1e-12)


def test_a_realization_of_a_measured_sea_has_its_variance():
    f = np.linspace(0.04, 0.39, 36)
    s_f = 2 * np.pi * np.asarray(SeaState(hs=2.0, tp=9.0).density(2 * np.pi * f))
    waves = realize(jax.random.PRNGKey(0), MeasuredSea.from_hz(f, s_f), n_harmonics=2250)
    variance = float(np.sum(np.asarray(waves.amplitude) ** 2) / 2)
    inside = (f >= 0.25 / (2 * np.pi)) & (f < 2.5 / (2 * np.pi))
    assert variance == pytest.approx(float(integrate.trapezoid(s_f[inside], f[inside])), rel=5e-3)


def test_weights_that_do_not_sum_to_one_are_normalised_with_a_warning(tmp_path):
    path = tmp_path / "states.csv"
    path.write_text("Hm0,Te,weights\n1.0,7.0,2\n2.0,8.0,6\n")
    with pytest.warns(UserWarning, match="normalised"):
        states = seastates.read_sea_states(path)
    np.testing.assert_allclose(states.weights, [0.25, 0.75])
    np.testing.assert_allclose(states.tp, np.array([7.0, 8.0]) / seastates.te_over_tp("bretschneider"))
    path.write_text("Hm0,Te,weights\n1.0,seven,2\n")
    with pytest.raises(seastates.SiteDataError, match="line 2"):
        seastates.read_sea_states(path)


def test_the_pacwave_clusters_read_with_consistent_periods():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # Tp = Te / 0.858 in the file: consistent with Bretschneider, so no warning
        states = seastates.read_sea_states(PACWAVE)
    assert len(states) == 32 and states.weights.sum() == pytest.approx(1.0)


def test_an_occurrence_table_leaves_empty_bins_out(tmp_path):
    path = tmp_path / "scatter.csv"
    path.write_text("Hm0\\Te,6.5,7.5,8.5\n0.75,10,,20\n1.25,0,30,40\n")
    states = seastates.read_scatter(path)
    assert len(states) == 4  # the blank and the zero cells are empty bins
    np.testing.assert_allclose(states.weights, [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(states.te, [6.5, 8.5, 7.5, 8.5])
    hours = seastates.read_scatter(path, units="hours")
    np.testing.assert_allclose(hours.hours, [10, 20, 30, 40])
    path.write_text("Height,6.5\n1,2\n")
    with pytest.raises(seastates.SiteDataError, match="corner"):
        seastates.read_scatter(path)


def _two_states():
    return seastates.SeaStates(hm0=np.array([1.5, 3.0]), te=np.array([7.0, 8.5]), tp=np.array([7.0, 8.5]) / 0.8572, weights=np.array([0.6, 0.4]), source="test")


@_TINY_SITE
@pytest.mark.slow
def test_one_sea_state_of_weight_one_is_its_own_ensemble_times_a_year(tmp_path):
    states = seastates.SeaStates(hm0=np.array([2.0]), te=np.array([7.5]), tp=np.array([7.5 / 0.8572]), weights=np.array([1.0]))
    settings = site.SiteSettings(**TINY)
    summary = site.run_site(states, settings, tmp_path / "one")
    # The same ensemble, computed directly with its documented keys and starting pressure.
    import equinox as eqx

    params = settings.params()
    params = eqx.tree_at(lambda p: p.hp.initial_pressure, params, site.initial_hp_pressure(params, (2.0 / 4.25) * (9.5 / (7.5 / 0.8572))))
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(0), 0), 2)
    levels = mc.default_levels(params, 0.02)
    # On as many devices as the site study uses (another test's `wecjax` command may have given
    # this process two): the same program, so the same rounding.
    n = jax.local_device_count()
    run = mc.sharded_ensemble_statistics if n > 1 and 2 % n == 0 else mc.ensemble_statistics
    sums = run(params, states.sea(0), keys, levels, settings=settings.stream(), solver=presets.for_model("compressible", settings.stream().rtol))
    direct = mc.monte_carlo(jax.device_get(sums), levels)
    np.testing.assert_allclose(summary["annual_bore_wear_rate"], site.SECONDS_PER_YEAR * direct["bore_wear_rate"], rtol=1e-9)
    assert summary["annual_energy_mwh"] == pytest.approx(8766 * float(direct["mean_power"]) / 1e6, rel=1e-9)
    assert summary["years_to_wear_limit"] == pytest.approx(1e-4 / max(summary["annual_bore_wear_rate"]))


@_TINY_SITE
@pytest.mark.slow
def test_a_cut_out_locks_the_machine_and_counts_its_hours(tmp_path):
    summary = site.run_site(_two_states(), site.SiteSettings(**TINY, cut_out_hs=2.0), tmp_path / "cut")
    locked = summary["sea_states"][1]
    assert locked["cut_out"] and locked["mean_power"] == 0 and locked["bore_wear_peak"] == 0
    assert summary["cut_out_hours"] == pytest.approx(0.4 * 8766)
    assert summary["n_simulated"] == 1
    for name in ("summary.json", "results.nc", "site_matrices.png", "annual_wear_profile.png"):
        assert (tmp_path / "cut" / name).exists()


@_TINY_SITE
def test_a_resumed_site_study_is_identical_to_an_uninterrupted_one(tmp_path):
    settings = site.SiteSettings(**TINY)
    whole = site.run_site(_two_states(), settings, tmp_path / "a")
    site.run_site(_two_states(), settings, tmp_path / "b")
    (tmp_path / "b" / "sea_states" / "0001.npz").unlink()  # as if stopped before the second sea state
    (tmp_path / "b" / "sea_states" / "0000.npz").write_bytes(b"truncated")  # and the first file damaged
    lines = []
    resumed = site.run_site(_two_states(), settings, tmp_path / "b", progress=lines.append)
    assert any("cannot be read" in line for line in lines)
    for key in ("annual_bore_wear_rate", "annual_ring_wear", "annual_energy_mwh", "peak_position"):
        assert resumed[key] == whole[key], key
    # Seeds differ per sea state: the two sea states' realizations are not the same phases.
    with pytest.raises(site.SiteError, match="other settings"):
        site.run_site(_two_states(), site.SiteSettings(**{**TINY, "seed": 1}), tmp_path / "b")


@_TINY_SITE
@pytest.mark.slow
def test_the_site_command_runs_the_pacwave_file_and_refuses_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("Hm0,Te,weights\n1.0,7.0,x\n")
    assert main(["site", "--sea-states", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv, line 2" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
    sub = tmp_path / "two.csv"
    sub.write_text("\n".join(PACWAVE.read_text().splitlines()[:3]) + "\n")
    args = [
        "site",
        "--sea-states",
        str(sub),
        "--realizations",
        "2",
        "--duration",
        "60",
        "--t-start",
        "30",
        "--chunk",
        "30",
        "--out",
        str(tmp_path / "run"),
        "--json",
    ]
    assert main(args) == 0
    out = capsys.readouterr()
    summary = json.loads(out.out)
    for key in (
        "n_sea_states",
        "hours",
        "mean_hm0",
        "mean_te",
        "annual_bore_wear_rate",
        "annual_bore_wear_rate_ci",
        "levels",
        "peak_annual_bore_wear",
        "peak_position",
        "annual_ring_wear",
        "annual_energy_mwh",
        "years_to_wear_limit",
        "cut_out_hours",
        "sea_states",
    ):
        assert key in summary, key
    assert "normalised" in out.err  # two of 32 clusters do not sum to 1
    assert set(summary["sea_states"][0]) >= {"hm0", "te", "tp", "weight", "bore_wear_peak", "mean_power"}


@pytest.mark.slow
def test_the_site_objective_gradient_matches_finite_differences():
    import equinox as eqx

    from wecjax import design, site_design
    from wecjax.fused import Batching, FusedSolver, Newton

    states = _two_states()
    base = site.SiteSettings().params()
    settings = mc.StreamSettings(duration=40.0, t_start=20.0, chunk=20.0, soft_width=0.05)
    obj = site_design.SiteObjective(
        seas=site_design.stacked_seas(states),
        weights=jax.numpy.asarray(states.weights),
        start_scale=jax.numpy.asarray((states.hm0 / 4.25) * (9.5 / states.tp)),
        levels=mc.default_levels(base, 0.1),
        settings=settings,
        penalty=design.Penalty(ring_weight=0.5),
    )
    keys = site_design.site_keys(0, len(states), 2)
    solver = FusedSolver(method="kvaerno3", newton=Newton(valves=None), batching=Batching(max_lanes=None, steps_per_write=0))
    d = design.Design.of(base, ["motor.generator_damping"])
    value_and_grad = eqx.filter_jit(lambda d: design.value_and_grad(d, keys, obj, base, solver=solver))
    (j, _), g = value_and_grad(d)
    f = lambda d: value_and_grad(d)[0][0]  # noqa: E731  (the differences from the same program's values)
    h = 2e-2
    shifted = lambda s: design.Design(u={"motor.generator_damping": d.u["motor.generator_damping"] + s})  # noqa: E731
    fd = (float(f(shifted(h))) - float(f(shifted(-h)))) / (2 * h)
    # The gradient holds the step sequence fixed and the difference does not: they agree to the
    # solver's step-sequence noise (about 1e-3 here), not to rounding.
    assert float(g.u["motor.generator_damping"]) == pytest.approx(fd, rel=1e-2)


@pytest.mark.slow
def test_optimise_for_a_site_reports_out_of_sample_and_elasticities(tmp_path, capsys):
    path = tmp_path / "two.csv"
    path.write_text("Hm0,Te,weights\n1.5,7.0,0.6\n3.0,8.5,0.4\n")
    argv = [
        "optimise",
        "--sea-states",
        str(path),
        "--params",
        "motor.generator_damping",
        "--iterations",
        "0",
        "--realizations",
        "4",
        "--duration",
        "20",
        "--t-start",
        "10",
        "--chunk",
        "10",
        "--elasticities",
        "--json",
    ]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    for side in ("best", "reference"):
        assert result["out_of_sample"][side]["annual_energy_mwh"] > 0
    assert result["out_of_sample"]["seed"] == 1  # fresh realizations
    e = result["elasticities"]["motor.generator_damping"]
    assert np.isfinite(e["elasticity"]) and e["ci"] > 0
    assert result["gradient"] == "forward"  # auto: one free parameter
    assert main(argv[:-2] + ["--realizations", "3", "--elasticities"]) == 2  # 3 realizations do not split into 4 groups


@_TINY_SITE
def test_site_options_from_a_config_file_and_the_command_line(tmp_path, capsys):
    path = tmp_path / "two.csv"
    path.write_text("Hm0,Te,weights\n1.5,7.0,0.6\n3.0,8.5,0.4\n")
    cfg = tmp_path / "site.toml"
    cfg.write_text(
        'realizations = 2\nduration = 60.0\nt_start = 30.0\nchunk = 30.0\ncut_out_hs = 2.0\nseed = 5\n[parameters]\n"motor.generator_damping" = 25.0\n'
    )
    assert main(["site", "--sea-states", str(path), "--config", str(cfg), "--seed", "7", "--out", str(tmp_path / "o"), "--json"]) == 0
    capsys.readouterr()
    meta = json.loads((tmp_path / "o" / "site.json").read_text())
    assert meta["settings"]["seed"] == 7  # the command line over the file
    assert meta["settings"]["cut_out_hs"] == 2.0 and meta["settings"]["realizations"] == 2
    assert meta["settings"]["overrides"] == [["motor.generator_damping", 25.0]]


@_TINY_SITE
@pytest.mark.slow
def test_a_site_study_on_dask_workers_is_the_in_process_one(tmp_path):
    from dask.distributed import Client, LocalCluster

    settings = site.SiteSettings(**TINY)
    here = site.run_site(_two_states(), settings, tmp_path / "here")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, Client(cluster) as client:
        there = site.run_site(_two_states(), settings, tmp_path / "there", client=client)
    # Dask's single-threaded workers round differently from the in-process multi-threaded XLA
    # code (test_wear.py): the same realizations, equal to rounding, where a level crossing
    # that falls on the line can flip (so the peak, not every level).
    for key in ("annual_ring_wear", "annual_energy_mwh"):
        assert there[key] == pytest.approx(here[key], rel=1e-6), key
    assert there["peak_annual_bore_wear"] == pytest.approx(here["peak_annual_bore_wear"], rel=2e-2)
