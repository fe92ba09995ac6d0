"""Crossings, wear, spectra, streaming Monte Carlo and the resumable main job."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wecjax
from wecjax import crossings, montecarlo, spectra, wear


def test_hard_crossings_of_a_sine():
    # x = A sin(omega t) over n full periods crosses every level |c| < A exactly 2n times.
    a, omega, periods = 1.3, 2.0, 7
    t = np.linspace(0.0, periods * 2 * np.pi / omega, 20001)
    x = a * np.sin(omega * t + 0.1)
    levels = np.linspace(-1.2, 1.2, 25)
    np.testing.assert_array_equal(np.asarray(crossings.hard_crossings(x, levels)), 2 * periods)
    assert float(crossings.hard_crossings(x, jnp.array([1.5]))[0]) == 0.0


def test_hard_crossings_of_two_sines_against_brute_force():
    t = np.linspace(0.0, 100.0, 100001)
    x = np.sin(0.7 * t) + 0.3 * np.sin(6.3 * t + 1.0)  # a wave plus an HFO-like ripple
    levels = np.linspace(-1.25, 1.25, 51)
    brute = [np.sum((x[:-1] - c) * (x[1:] - c) < 0) for c in levels]
    np.testing.assert_array_equal(np.asarray(crossings.hard_crossings(x, levels)), brute)
    # Weighted sums: the weight of each crossing interval.
    w = np.abs(np.cos(t[:-1]))
    brute_w = [np.sum(w[(x[:-1] - c) * (x[1:] - c) < 0]) for c in levels]
    np.testing.assert_allclose(np.asarray(crossings.hard_crossings(x, levels, weights=w)), brute_w, rtol=1e-9)  # cumsum rounding
    # Zero crossings of sin(0.7 t) on (0, 100]: one at every multiple of pi/0.7.
    assert int(crossings.hard_crossings(np.sin(0.7 * t), np.array([0.0]))[0]) == int(100 * 0.7 / np.pi)


def test_hard_crossings_with_samples_on_levels_and_several_weightings():
    # Samples exactly on a level, and flat stretches on one, against the definition
    # min(x_k, x_k+1) < c < max(x_k, x_k+1): touching or resting on a level is no crossing.
    levels = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    x = np.array([0.0, 0.0, 0.5, 0.2, -0.5, -0.5, -1.2, 0.0, 1.0, 1.0, 0.0, -0.3])
    w = np.stack([np.ones(x.size - 1), np.arange(1.0, x.size)])
    brute = np.array([[np.sum(wj[(np.minimum(x[:-1], x[1:]) < c) & (c < np.maximum(x[:-1], x[1:]))]) for c in levels] for wj in w])
    both = np.asarray(crossings.hard_crossings(x, levels, weights=w))
    np.testing.assert_array_equal(both, brute)
    for j in range(2):
        np.testing.assert_array_equal(np.asarray(crossings.hard_crossings(x, levels, weights=w[j])), brute[j])
    counts = crossings.level_counts(x, levels)
    np.testing.assert_array_equal(np.asarray(counts.at_or_below), np.searchsorted(levels, x, side="right"))
    np.testing.assert_array_equal(np.asarray(counts.below), np.searchsorted(levels, x, side="left"))
    np.testing.assert_array_equal(np.asarray(crossings.hard_crossings(x, levels, weights=w, counts=counts)), brute)
    with pytest.raises(ValueError, match="weights must be"):
        crossings.hard_crossings(x, levels, weights=w[:, 1:])


def test_soft_counts_converge_to_hard_counts():
    t = np.linspace(0.0, 60.0, 6001)
    x = np.sin(0.9 * t) + 0.05 * np.sin(7.0 * t)
    levels = np.array([-0.5, 0.013, 0.3])  # no sample exactly on a level (that counts 1/2 softly)
    hard = np.asarray(crossings.hard_crossings(x, levels))
    errors = [np.max(np.abs(np.asarray(crossings.soft_crossings(x, levels, w)) - hard)) for w in (1e-1, 1e-2, 1e-3, 1e-4)]
    assert errors[0] > errors[1] > errors[2] >= errors[3]
    assert errors[-1] < 1e-2
    # ... and are differentiable.
    g = jax.grad(lambda s: crossings.soft_crossings(s * x, levels, 1e-2).sum())(1.0)
    assert np.isfinite(float(g))


def test_soft_counts_with_several_weightings_at_once():
    # Each row of a (k, n - 1) weights array gives what that weighting alone gives, and both equal
    # the defining sum, evaluated here in numpy: sum_k w_k |sigma((x_{k+1} - c)/s) - sigma((x_k - c)/s)|.
    t = np.linspace(0.0, 20.0, 2001)
    x = np.sin(0.9 * t) + 0.05 * np.sin(7.0 * t)
    levels = np.array([-0.5, 0.013, 0.3, 0.77])
    width = 2e-2
    w = np.stack([np.ones(t.size - 1), np.abs(np.cos(t[:-1])) * 1e7])  # counts, and a pressure-like weight
    sig = 1.0 / (1.0 + np.exp(-(x[None, :] - levels[:, None]) / width))
    brute = np.einsum("lk,jk->jl", np.abs(np.diff(sig, axis=1)), w)
    both = np.asarray(crossings.soft_crossings(x, levels, width, weights=w))
    assert both.shape == (2, levels.size)
    np.testing.assert_allclose(both, brute, rtol=1e-12)
    for j in range(2):
        np.testing.assert_allclose(np.asarray(crossings.soft_crossings(x, levels, width, weights=w[j])), both[j], rtol=1e-14)
    with pytest.raises(ValueError, match="weights must be"):
        crossings.soft_crossings(x, levels, width, weights=w[:, 1:])


def test_reversals_with_hysteresis():
    v = np.array([0.0, 1e-9, -1e-9, 0.5, 0.2, -0.3, -1e-9, 1e-9, -0.1, 0.4])
    count, sign = crossings.reversals(v, 1e-6)
    assert int(count) == 2 and float(sign) == 1.0  # signs + + - (jitter ignored) - +
    count, _ = crossings.reversals(v[5:], 1e-6, last_sign=1.0)  # continued from a previous chunk
    assert int(count) == 2


def test_wear_formula_by_hand():
    # 12 crossings at 10 MPa each over 100 s, k = 1e-18 m^2/N, t_R = 3 mm:
    # h_dot = k P kappa t_R = 1e-18 * 1e7 * 0.12 * 3e-3 = 3.6e-15 m/s.
    assert float(wear.bore_wear_rate(12 * 1e7, 100.0)) == pytest.approx(3.6e-15)
    # Ring: int P |V| dt = 1e7 Pa * 0.5 m/s * 100 s -> k * that / T = 5e-12 m/s.
    assert float(wear.ring_wear_rate(1e7 * 0.5 * 100.0, 100.0)) == pytest.approx(5e-12)


def test_periodogram_of_a_sine():
    # A sine of amplitude a has variance a^2/2: the PSD integrates to it, peaked at its omega.
    dt, n = 0.01, 5000
    t = dt * np.arange(n)
    omega0 = 2 * np.pi * 25 / (n * dt)  # on a bin
    psd = np.asarray(spectra.segment_periodogram(0.02 * np.sin(omega0 * t), dt))
    om = np.asarray(spectra.psd_frequencies(n, dt))
    assert om[np.argmax(psd)] == pytest.approx(omega0)
    assert np.sum(psd) * (om[1] - om[0]) == pytest.approx(0.02**2 / 2, rel=1e-6)


def test_confidence_interval_covers_a_known_mean():
    # Monte Carlo statistics against a known distribution: 95 % t-intervals from samples of
    # N(3, 2^2) cover 3 in about 95 % of 2000 repeats.
    rng = np.random.default_rng(0)
    hits = 0
    for _ in range(2000):
        m, sd, half = montecarlo.confidence_interval(rng.normal(3.0, 2.0, size=8))
        hits += abs(m - 3.0) <= half
    assert 0.93 < hits / 2000 < 0.97


# The tests of short_study_settings run on one pytest-xdist worker (--dist loadgroup), so that its
# programs are traced and compiled once.
_SHORT_STUDY = pytest.mark.xdist_group("short_study")


@pytest.fixture(scope="module")
def short_study_settings():
    from wecjax.study import StudySettings

    # Two equal batches, so that each model compiles one program (a last, smaller batch is another shape).
    return StudySettings(realizations=4, batch=2, duration=40.0, t_start=10.0, chunk=10.0, level_spacing=0.1)


@pytest.mark.slow
def test_streaming_counts_equal_counts_of_the_full_record(params):
    sea = wecjax.SeaState(4.25, 9.5)
    key = jax.random.PRNGKey(5)
    levels = montecarlo.default_levels(params, 0.1)
    st = montecarlo.StreamSettings(duration=40.0, t_start=10.0, chunk=10.0)
    sums = montecarlo.wear_statistics(params, wecjax.realize(key, sea), levels, settings=st)
    assert int(sums.result) == 0 and float(sums.time) == pytest.approx(30.0)
    exc = wecjax.sea_excitation(key, sea, params.body, 40.0)
    sol = wecjax.simulate(params, exc, t1=40.0, save_dt=0.01)
    x = np.asarray(sol.state("X"))[np.asarray(sol.ts) >= 10.0 - 1e-9]
    direct = np.array([np.sum((x[:-1] - c) * (x[1:] - c) < 0) for c in levels])
    # One solve versus four chunked solves: the same trajectory to the solver tolerance, so the
    # counts agree except where a sample sits within ~1e-6 m of a level.
    assert np.sum(np.abs(np.asarray(sums.crossings) - direct)) <= 2
    assert direct.sum() > 50


@_SHORT_STUDY
@pytest.mark.slow
def test_resumed_study_equals_uninterrupted(tmp_path, short_study_settings):
    from wecjax.study import run_study

    a = run_study(short_study_settings, tmp_path / "a", progress=lambda m: None)
    batches = sorted((tmp_path / "a" / "batches").glob("*.npz"))
    assert len(batches) == 4  # 2 models x 2 batches
    # Interrupt: lose the last batch of each model and the outputs, then rerun.
    for path in batches[1::2]:
        path.unlink()
    (tmp_path / "a" / "summary.json").unlink()
    messages = []
    b = run_study(short_study_settings, tmp_path / "a", progress=messages.append)
    assert sum("reused" in m for m in messages) == 2
    for key in (
        "bore_wear_rate",
        "crossing_rate",
        "ring_wear_rate",
        "velocity_zero_crossing_rate",
        "bore_wear_rate_incompressible",
        "blocked_fraction",
        "hfo_amplitude_median",
        "hfo_cycles_per_blocked_period",
        "mid_stroke_ratio",
    ):
        np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]))
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    for key in (
        "n_realizations",
        "levels",
        "bore_wear_rate",
        "bore_wear_rate_ci",
        "bore_wear_rate_incompressible",
        "crossing_rate",
        "mean_pressure",
        "ring_wear_rate",
        "velocity_zero_crossing_rate",
        "mean_power",
        "wall_seconds",
        "blocked_fraction",
        "blocked_fraction_incompressible",
        "hfo_amplitude_median",
        "hfo_cycles_per_blocked_period",
        "hfo_peak_omega",
        "mid_stroke_ratio",
        "ratio_at_minus_0_02",
    ):
        assert key in summary
    assert 0 < summary["blocked_fraction"] < 1 and 0 < summary["blocked_fraction_incompressible"] < 1
    assert summary["n_realizations"] == 4
    for name in ("results.nc", "wear_profile.png", "compressible_vs_incompressible.png", "hfo_spectrum.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0


@_SHORT_STUDY
@pytest.mark.slow
def test_a_damaged_batch_file_is_recomputed_and_a_broken_study_record_named(tmp_path, short_study_settings):
    from wecjax.study import StudyError, run_study

    a = run_study(short_study_settings, tmp_path / "a", progress=lambda m: None)
    batch = sorted((tmp_path / "a" / "batches").glob("*.npz"))[0]
    batch.write_bytes(batch.read_bytes()[:100])  # truncated, as by a crash mid-write outside the atomic rename
    messages = []
    b = run_study(short_study_settings, tmp_path / "a", progress=messages.append)
    assert any("cannot be read" in m and batch.name in m for m in messages)
    np.testing.assert_array_equal(np.asarray(a["bore_wear_rate"]), np.asarray(b["bore_wear_rate"]))
    (tmp_path / "a" / "study.json").write_text("{not json")
    with pytest.raises(StudyError, match="study.json is not a readable study record"):
        run_study(short_study_settings, tmp_path / "a", progress=lambda m: None)


def test_study_refuses_other_settings_in_the_same_folder(tmp_path, short_study_settings):
    import dataclasses

    from wecjax.study import StudyError, run_study

    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "study.json").write_text(json.dumps({"fingerprint": "something else"}))
    with pytest.raises(StudyError, match="other settings"):
        run_study(dataclasses.replace(short_study_settings, seed=1), tmp_path / "s", progress=lambda m: None)


def test_sampling_at_10_ms_misses_no_crossings(params):
    # The streaming statistics sample every 0.01 s (justified in wecjax.crossings from omega_n
    # <= 12.3 rad/s inside the end stops). Sampling 5x finer finds the same crossings.
    exc = wecjax.sea_excitation(jax.random.PRNGKey(2), wecjax.SeaState(4.25, 9.5), params.body, 40.0)
    sol = wecjax.simulate(params, exc, t1=40.0, save_dt=0.002)
    x = np.asarray(sol.state("X"))
    levels = montecarlo.default_levels(params, 0.02)
    fine = np.asarray(crossings.hard_crossings(x, levels))
    coarse = np.asarray(crossings.hard_crossings(x[::5], levels))
    assert fine.sum() > 200
    assert np.sum(np.abs(fine - coarse)) <= 2


@_SHORT_STUDY
@pytest.mark.slow
def test_dask_results_do_not_depend_on_the_worker_count(tmp_path, short_study_settings):
    # Each batch is one task and the same computation on whichever worker runs it (Dask's
    # workers are single-threaded, OMP_NUM_THREADS=1, and each is pinned to one CPU, so XLA's
    # thread pool has the same size in each), so one worker and two workers must give the same
    # batches bit for bit. (In-process runs use XLA's multi-threaded CPU code and can differ
    # from both in the last digits: rounding, not physics.)
    import dataclasses
    import os

    pytest.importorskip("dask.distributed")
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("pinning needs os.sched_getaffinity (Linux)")
    from wecjax.cluster import local_client
    from wecjax.study import run_study

    settings = dataclasses.replace(short_study_settings, incompressible=False)
    cpus = sorted(os.sched_getaffinity(0))
    runs = {}
    for n in (1, 2):
        with local_client(n, pin=True) as client:
            # wecjax.cluster pins worker i to the i-th CPU, every thread of it.
            pinned = client.run(lambda: sorted({tuple(sorted(os.sched_getaffinity(int(t)))) for t in os.listdir("/proc/self/task")}))
            assert sorted(pinned.values()) == [[(cpus[i % len(cpus)],)] for i in range(n)]
            messages = []
            runs[n] = run_study(settings, tmp_path / f"dask{n}", progress=messages.append, client=client)
        assert any(f"to {n} Dask workers" in m for m in messages)
    for path in sorted((tmp_path / "dask1" / "batches").glob("*.npz")):
        with np.load(path) as a, np.load(tmp_path / "dask2" / "batches" / path.name) as b:
            for name in a.files:
                np.testing.assert_array_equal(a[name], b[name], err_msg=f"{path.name}: {name}")
    np.testing.assert_array_equal(np.asarray(runs[1]["bore_wear_rate"]), np.asarray(runs[2]["bore_wear_rate"]))
    assert runs[1]["n_realizations"] == 4


def test_local_clusters_pin_by_default_only_when_they_take_every_cpu():
    import os

    pytest.importorskip("dask.distributed")
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("pinning needs os.sched_getaffinity (Linux)")
    from wecjax.cluster import should_pin

    n = len(os.sched_getaffinity(0))
    assert should_pin(n) and should_pin(n + 1)
    assert not should_pin(n - 1) or n == 1  # fewer workers than CPUs: left free ...
    assert should_pin(1, True) and not should_pin(n, False)  # ... unless asked


@pytest.mark.slow
def test_a_study_made_with_loop_kernels_is_another_study(short_study_settings, monkeypatch):
    # Loop kernels reorder XLA's arithmetic (results move by rounding, carried to the tolerance by
    # the adaptive steps), so whether they were on is part of what a batch was computed with.
    from wecjax import study

    monkeypatch.setattr(study, "loop_kernels_active", lambda: True)
    on = short_study_settings.fingerprint()
    monkeypatch.setattr(study, "loop_kernels_active", lambda: False)
    assert short_study_settings.fingerprint() != on


@_SHORT_STUDY
@pytest.mark.slow
def test_study_with_the_fused_solver_matches_the_default(tmp_path, short_study_settings):
    import dataclasses

    from wecjax.study import run_study

    assert short_study_settings.solver == "fused"  # the default
    slow = dataclasses.replace(short_study_settings, solver="diffrax")
    # A study run with another solver is another study: its batches are never reused.
    assert slow.fingerprint() != short_study_settings.fingerprint()
    a = run_study(slow, tmp_path / "diffrax", progress=lambda m: None)
    b = run_study(short_study_settings, tmp_path / "fused", progress=lambda m: None)
    # Two solvers of the same equations at rtol = atol = 1e-6: diffrax's Kvaerno3 against the
    # fused loop's Kvaerno4 (compressible) and Kvaerno3 (incompressible), with different Newton
    # iterations and step histories.
    for key in ("ring_wear_rate", "mean_power", "ring_wear_rate_incompressible"):
        np.testing.assert_allclose(np.asarray(b[key]), np.asarray(a[key]), rtol=1e-4, err_msg=key)
    np.testing.assert_allclose(np.asarray(b["bore_wear_rate"]), np.asarray(a["bore_wear_rate"]), rtol=1e-3, atol=1e-3 * float(np.max(a["bore_wear_rate"])))
    with pytest.raises(ValueError, match="solver"):
        dataclasses.replace(short_study_settings, solver="rk4")


@_SHORT_STUDY
@pytest.mark.slow
def test_study_on_two_devices_runs_batches_together_and_matches_one_device(tmp_path, short_study_settings):
    # In a fresh process with 2 JAX CPU devices (what `wecjax run --devices 2` sets up), the
    # fused study runs its two equal batches at once, one per device. The per-device program is
    # compiled differently from the one-device one (threading), so the batches agree with the
    # one-device run's to rounding carried by the adaptive steps, not bit for bit.
    import dataclasses
    import subprocess
    import sys
    import textwrap

    from wecjax.study import run_study

    settings = dataclasses.replace(short_study_settings, incompressible=False)
    run_study(settings, tmp_path / "one", progress=lambda m: None)
    child = textwrap.dedent(f"""
        import jax
        jax.config.update("jax_num_cpu_devices", 2)
        jax.config.update("jax_enable_x64", True)
        import json
        from wecjax import montecarlo as mc
        from wecjax.study import StudySettings, run_study
        messages = []
        settings = {settings!r}
        run_study(settings, {str(tmp_path / "two")!r}, progress=messages.append)
        # The study's own ensemble (its machine, sea, keys, levels, settings and solver), so
        # that the program its batches ran is the one called here.
        params, sea = settings.params(), settings.sea()
        keys = jax.random.split(jax.random.PRNGKey(settings.seed), settings.realizations)
        levels = mc.default_levels(params, settings.level_spacing)
        st, solver = settings.stream(), settings.solver_for("compressible")
        sums = mc.sharded_ensemble_statistics(params, sea, keys, levels, settings=st, solver=solver)
        try:
            mc.sharded_ensemble_statistics(params, sea, keys[:3], levels, settings=st, solver=solver)
            refused = False
        except ValueError as err:
            refused = "split evenly" in str(err)
        print(json.dumps({{"devices": jax.local_device_count(), "output_devices": len(sums.ring.sharding.device_set),
                           "refused": refused, "together": sum("2 batches at once on 2 devices" in m for m in messages)}}))
    """)
    out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report == {"devices": 2, "output_devices": 2, "refused": True, "together": 2}
    files = sorted((tmp_path / "one" / "batches").glob("*.npz"))
    assert len(files) == 2
    for path in files:
        with np.load(path) as a, np.load(tmp_path / "two" / "batches" / path.name) as b:
            np.testing.assert_array_equal(a["result"], b["result"])
            for name in ("ring", "energy", "sliding", "pressure"):
                np.testing.assert_allclose(b[name], a[name], rtol=2e-5, err_msg=f"{path.name}: {name}")  # 5e-6 seen
            # Per-level soft sums move more where few crossings fall inside a soft width (5e-5 seen).
            np.testing.assert_allclose(
                b["soft_pressure_at_crossings"], a["soft_pressure_at_crossings"], rtol=1e-4, atol=1e-4 * float(np.max(a["soft_pressure_at_crossings"]))
            )


def test_batches_are_grouped_by_model_and_size_for_the_devices():
    from wecjax.study import device_rounds

    todo = [
        ("compressible", 0, 8),
        ("compressible", 8, 16),
        ("compressible", 16, 24),
        ("compressible", 24, 28),
        ("incompressible", 0, 8),
        ("incompressible", 8, 16),
    ]
    assert device_rounds(todo, 2) == [todo[0:2], [todo[2]], [todo[3]], todo[4:6]]
    assert device_rounds(todo, 3) == [todo[0:3], [todo[3]], todo[4:6]]
    assert device_rounds(todo, 1) == [[t] for t in todo]


@pytest.mark.slow
def test_a_new_sea_state_or_cylinder_reuses_the_compiled_ensemble(params):
    """Float parameters are traced, not baked in: after one call, another Hs and another cylinder
    compile nothing (counted by JAX's compile and cache-load events), for the ensemble and for ``simulate``, and
    the ensemble gives what a program compiled for those values as constants gives."""
    compiles = []

    def listen(event, _secs, **kw):
        # A program compiled, or loaded from the persistent compilation cache (tests/conftest.py):
        # either way one that was not already in this process.
        if event in ("/jax/core/compile/backend_compile_duration", "/jax/compilation_cache/cache_retrieval_time_sec"):
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        _check_compiles_and_values(params, compiles)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def _check_compiles_and_values(params, compiles):
    from wecjax.fused import Batching, FusedSolver

    K3 = FusedSolver(method="kvaerno3", batching=Batching(max_lanes=None, steps_per_write=0))
    from wecjax.config import resize_cylinder

    settings = montecarlo.StreamSettings(duration=4.0, t_start=2.0, chunk=2.0)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    levels = montecarlo.default_levels(params, 0.25)
    run = lambda p, sea: montecarlo.ensemble_statistics(p, sea, keys, levels, settings=settings, solver=K3)  # noqa: E731
    jax.block_until_ready(run(params, wecjax.SeaState(4.25, 9.5)))
    other, sea = resize_cylinder(params, 2.0, params.cylinder.volume), wecjax.SeaState(3.0, 8.0)
    before = len(compiles)
    got = run(other, sea)
    assert len(compiles) == before
    # The same values as compile-time constants: the call jitted with nothing traced, so that
    # the machine, the sea state and the keys are constants of the program.
    baked = jax.jit(lambda: montecarlo.ensemble_statistics(other, sea, keys, levels, settings=settings, solver=K3))()
    assert len(compiles) > before
    assert float(got.energy[0]) > 0
    # The same for a single simulation.
    exc = wecjax.sea_excitation(keys[0], sea, params.body, 2.0)
    jax.block_until_ready(wecjax.simulate(params, exc, t1=2.0).ys)
    before = len(compiles)
    jax.block_until_ready(wecjax.simulate(other, exc, t1=2.0).ys)
    assert len(compiles) == before
    # Another program (constants folded) agrees to within what the solver tolerance (1e-6) allows,
    # not bit for bit: its rounding differs, so do its adaptive steps (num_steps is not compared),
    # and the statistics move by more than the tolerance itself. Measured (the same
    # comparison, keys from PRNGKey 3, 4, 5): up to 1.2e-6, 8.8e-7 and 6.0e-6 of each statistic's
    # largest value, and 2.9e-7, 8.1e-7 and 1.6e-5 with the Jacobian by forward-mode tangents
    # (FusedSolver(model_jacobian=False)). A parameter baked in wrongly moves them by order one.
    np.testing.assert_array_equal(got.result, baked.result)
    for name in (
        "time",
        "crossings",
        "pressure_at_crossings",
        "soft_crossings",
        "soft_pressure_at_crossings",
        "reversals",
        "soft_reversals",
        "sliding",
        "ring",
        "pressure",
        "energy",
        "psd",
        "max_abs_x",
    ):
        a, b = np.asarray(getattr(got, name), float), np.asarray(getattr(baked, name), float)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4 * np.max(np.abs(b)), err_msg=name)
