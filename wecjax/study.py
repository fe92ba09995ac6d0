"""The main job: a resumable Monte Carlo wear study on one sea state and machine.

Realizations are integrated in batches (``jax.vmap`` within a batch); each finished batch's
per-realization sums are written to ``OUT/batches/<model>_<k>.npz`` at once, so an interrupted
study loses at most the batch in flight and a rerun with the same settings reuses every batch
on disk. Realization i always uses key i of ``jax.random.split(PRNGKey(seed), n)``, so the
result does not depend on where a run was interrupted.

Batches run in this process, or, given a ``dask.distributed`` client (``client=``; the CLI's
``--workers N`` starts a ``LocalCluster``, ``--scheduler ADDRESS`` joins a cluster), one task
per batch on the workers, each vmapping its batch. A batch is the same computation wherever
it runs (Dask workers are single-threaded: OMP_NUM_THREADS=1), so the results do not depend
on the number of workers, bit for bit on identical CPUs (tested). XLA's CPU code rounds
differently with another thread count, so an in-process run (multi-threaded) and a Dask run
agree to the solver tolerance, not bit for bit; so do runs with another batch size.

In process, with several local devices (on a CPU: ``jax_num_cpu_devices``, which ``wecjax run
--devices`` sets, one per core by default) the fused solver runs one batch per device at once
(:func:`wecjax.montecarlo.sharded_ensemble_statistics`): every core from one process and one
compile. Those results also agree with a one-device run to the solver tolerance, not bit for bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path

import jax
import numpy as np

from . import montecarlo as mc
from .defaults import RUN
from .fused import loop_kernels_active, presets
from . import spectra
from .config import BodyFile, reference_config, to_dict
from .model import Compressible, Incompressible
from .waves import SeaState

__all__ = ["StudySettings", "run_study", "StudyError", "device_rounds"]


class StudyError(RuntimeError):
    pass


# The HFO's spectral peak is looked for above this [rad/s]: above the wave band (0.25-2.5 rad/s)
# and its first harmonic, below the lowest omega_min of the paper's cylinders (3.93 rad/s, L = 4 m).
HFO_SEARCH_FROM = 3.0


@dataclasses.dataclass(frozen=True)
class StudySettings:
    """Everything that defines a study (and its fingerprint for resuming); the defaults are
    :data:`wecjax.defaults.RUN`'s."""

    hs: float = RUN["hs"]
    tp: float = RUN["tp"]
    half_length: float = RUN["length"]
    volume: float | None = RUN["volume"]
    realizations: int = RUN["realizations"]
    batch: int = RUN["batch"]
    seed: int = RUN["seed"]
    duration: float = RUN["duration"]
    t_start: float = RUN["t_start"]
    chunk: float = RUN["chunk"]
    sample_dt: float = 0.01
    level_spacing: float = 0.02
    soft_width: float = 0.01
    incompressible: bool = True
    scheme: str = "paper"
    spectrum: str = RUN["spectrum"]  # or "jonswap" (wecjax.waves.SeaState)
    gamma: float = RUN["gamma"]  # JONSWAP peak enhancement
    solver: str = RUN["solver"]  # "fused" (wecjax.fused.FusedSolver) or "diffrax" (vmapped diffrax Kvaerno3)
    overrides: tuple = ()  # ((dotted path, value), ...)
    body: BodyFile | None = None  # your own buoy (a Capytaine file); None: the paper's hemisphere

    def __post_init__(self):
        if self.realizations < 1 or self.batch < 1:
            raise ValueError(f"realizations and batch must be >= 1, got realizations = {self.realizations}, batch = {self.batch}")
        if self.solver not in ("diffrax", "fused"):
            raise ValueError(f"solver must be 'diffrax' or 'fused', got {self.solver!r}")

    def sea(self) -> SeaState:
        return SeaState(hs=self.hs, tp=self.tp, spectrum=self.spectrum, gamma=self.gamma)

    def params(self):
        sized = {} if self.volume is None else {"volume": self.volume}
        return reference_config(half_length=self.half_length, body=self.body, overrides=dict(self.overrides), **sized)

    def stream(self) -> mc.StreamSettings:
        """The streaming settings each batch's ensemble runs with."""
        return mc.StreamSettings(duration=self.duration, t_start=self.t_start, chunk=self.chunk, sample_dt=self.sample_dt, soft_width=self.soft_width)

    def solver_for(self, model_name: str):
        """The fused solver of ``model_name``'s batches at the study's tolerance
        (:func:`wecjax.fused.presets.for_model`); None for the diffrax path."""
        if self.solver != "fused":
            return None
        return presets.for_model(model_name, self.stream().rtol)

    def fingerprint(self) -> str:
        fields = {k: v for k, v in dataclasses.asdict(self).items() if k != "batch"}
        fields["body_sha256"] = None if self.body is None else self.body.digest()  # the file's content, not only its path
        if self.solver == "fused":  # the fused solver's own settings are part of what a batch was computed with
            solvers = {name: self.solver_for(name) for name in ("compressible", "incompressible")}
            fields["fused_solver"] = {name: _settings_tree(solver) for name, solver in solvers.items()}
            # Loop kernels move results by rounding (wecjax.fused.xla): batches of one state only.
            fields["loop_kernels"] = loop_kernels_active()
        # What a batch file holds: a folder written by code with other sums is another study.
        fields["sums"] = sorted(mc.sums_to_arrays(mc._zeros(1, 1)))
        return hashlib.sha256(json.dumps(fields, sort_keys=True, default=list).encode()).hexdigest()[:16]


def _settings_tree(obj):
    """Every field of a settings object, defaults included (its repr hides them), as JSON-able
    nested dicts keyed by class name: what a fingerprint must see change."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {type(obj).__name__: {f.name: _settings_tree(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    if isinstance(obj, (tuple, list)):
        return [_settings_tree(x) for x in obj]
    return obj


def _save_batch(path: Path, arrays: dict):
    """Write a batch's sums in :func:`wecjax.montecarlo.sums_to_arrays`' form."""
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)  # atomic: a batch file is complete or absent


def _load_batch(path: Path) -> mc.WearSums:
    with np.load(path) as data:
        return mc.sums_from_arrays(data)


def _reusable_batch(path: Path, progress) -> mc.WearSums | None:
    """A batch file's sums, or None if there is none or it cannot be read (truncated, corrupt, or
    written by code with other sums): then it is removed with a warning, to be recomputed."""
    if not path.exists():
        return None
    try:
        return _load_batch(path)
    except Exception as err:  # noqa: BLE001 - numpy raises several kinds for a damaged .npz
        progress(f"warning: {path} cannot be read ({type(err).__name__}: {err}); recomputing it")
        path.unlink(missing_ok=True)
        return None


def _stack(parts):
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a, axis=0), *parts)


def _task_inputs(settings: StudySettings, model_name: str):
    """What a batch task needs: the machine, the model, every realization's key, the sea, the levels."""
    params = settings.params()
    model = {"compressible": Compressible(), "incompressible": Incompressible()}[model_name]
    keys = jax.random.split(jax.random.PRNGKey(settings.seed), settings.realizations)
    return params, model, keys, settings.sea(), mc.default_levels(params, settings.level_spacing)


def _batch_task(settings: StudySettings, model_name: str, lo: int, hi: int) -> dict:
    """One batch, as a self-contained task (for Dask workers): numpy arrays of its WearSums."""
    jax.config.update("jax_enable_x64", True)
    params, model, keys, sea, levels = _task_inputs(settings, model_name)
    return mc.sums_to_arrays(
        mc.ensemble_statistics(
            params, sea, keys[lo:hi], levels, model=model, settings=settings.stream(), scheme=settings.scheme, solver=settings.solver_for(model_name)
        )
    )


def _round_task(settings: StudySettings, model_name: str, bounds) -> list[dict]:
    """Equal-sized batches at once, one per local device (``montecarlo.sharded_ensemble_statistics``)."""
    params, model, keys, sea, levels = _task_inputs(settings, model_name)
    keys = jax.numpy.concatenate([keys[lo:hi] for lo, hi in bounds])
    data = mc.sums_to_arrays(
        mc.sharded_ensemble_statistics(
            params,
            sea,
            keys,
            levels,
            devices=jax.local_devices()[: len(bounds)],
            model=model,
            settings=settings.stream(),
            scheme=settings.scheme,
            solver=settings.solver_for(model_name),
        )
    )
    size = bounds[0][1] - bounds[0][0]
    return [{k: v[i * size : (i + 1) * size] for k, v in data.items()} for i in range(len(bounds))]


def device_rounds(todo, n_devices: int) -> list[list[tuple[str, int, int]]]:
    """How :func:`run_study` runs its batches on several local devices: the batches ``todo``
    ((model name, first realization, end) each, in study order) cut into rounds of consecutive
    batches of one model and one size, at most ``n_devices`` a round; a round's batches run at
    once, one per device (one compiled program for the round). Costs nothing to call."""
    rounds = []
    for task in todo:
        name, lo, hi = task
        last = rounds[-1] if rounds else None
        if last and len(last) < n_devices and last[0][0] == name and last[0][2] - last[0][1] == hi - lo:
            last.append(task)
        else:
            rounds.append([task])
    return rounds


def run_study(settings: StudySettings, out: str | Path, *, progress=None, client=None) -> dict:
    """Run (or resume) the study; write results under ``out``; return the summary dict.

    ``progress``, if given, is called with one line of text per finished or reused batch.
    ``client``: a ``dask.distributed.Client``; the missing batches then run as tasks on its
    workers (each batch saved as soon as it arrives).
    """
    progress = progress or (lambda message: None)
    out = Path(out)
    (out / "batches").mkdir(parents=True, exist_ok=True)
    if settings.realizations < 1 or settings.batch < 1:
        raise StudyError("realizations and batch must be >= 1")
    params = settings.params()
    stream = settings.stream()
    levels = mc.default_levels(params, settings.level_spacing)
    meta_path = out / "study.json"
    meta = {"fingerprint": settings.fingerprint(), "settings": dataclasses.asdict(settings)}
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text())
        except (OSError, ValueError) as err:
            raise StudyError(f"{meta_path} is not a readable study record ({err}); delete it or choose another --out folder") from None
        if not isinstance(old, dict) or old.get("fingerprint") != meta["fingerprint"]:
            raise StudyError(f"{out} holds a study with other settings; choose another --out folder or delete it")
    meta_path.write_text(json.dumps(meta, indent=1, default=list))
    models = [Compressible()] + ([Incompressible()] if settings.incompressible else [])
    start = time.perf_counter()
    bounds = [(lo, min(lo + settings.batch, settings.realizations)) for lo in range(0, settings.realizations, settings.batch)]
    paths = {(m.name, lo, hi): out / "batches" / f"{m.name}_{lo:05d}_{hi:05d}.npz" for m in models for lo, hi in bounds}
    todo, done = [], {}  # done: each batch's sums, reused from disk or computed now
    for (name, lo, hi), path in paths.items():
        sums = _reusable_batch(path, progress)
        if sums is not None:
            done[(name, lo, hi)] = sums
            progress(f"[{name}] realizations {lo}-{hi - 1}: reused from {path.name}")
        else:
            todo.append((name, lo, hi))

    def finished(task, data, seconds, together=1):
        name, lo, hi = task
        _save_batch(paths[task], data)
        done[task] = mc.sums_from_arrays(data)
        note = f", {together} batches at once on {together} devices" if together > 1 else ""
        progress(f"[{name}] realizations {lo}-{hi - 1} done in {seconds:.0f} s ({time.perf_counter() - start:.0f} s elapsed{note})")

    if client is None:
        # With several local devices (``jax_num_cpu_devices``; the CLI's --devices), the fused
        # solver runs one batch per device at once; otherwise batch after batch.
        n_devices = jax.local_device_count() if settings.solver == "fused" else 1
        for group in device_rounds(todo, n_devices):
            t0 = time.perf_counter()
            if n_devices == 1:
                results = [_batch_task(settings, *group[0])]
            else:
                results = _round_task(settings, group[0][0], [(lo, hi) for _, lo, hi in group])
            for task, data in zip(group, results):
                finished(task, data, time.perf_counter() - t0, together=len(group))
    elif todo:
        from dask.distributed import as_completed

        futures = {client.submit(_batch_task, settings, *task, pure=False): task for task in todo}
        progress(f"{len(todo)} batches submitted to {len(client.scheduler_info().get('workers', {}))} Dask workers")
        for future in as_completed(futures):
            finished(futures[future], future.result(), time.perf_counter() - start)
    results = {}
    for model in models:
        parts = [done[(model.name, lo, hi)] for lo, hi in bounds]
        results[model.name] = mc.monte_carlo(_stack(parts), levels)
    wall = time.perf_counter() - start
    summary = _summary(settings, results, levels, wall)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    _write_netcdf(out / "results.nc", results, settings, stream, to_dict(params))
    _plots(out, results, params, stream)
    return summary


def _summary(settings, results, levels, wall):
    c = results["compressible"]
    s = {
        "n_realizations": c["n_realizations"],
        "n_failed": c["n_failed"],
        "sea_state": {
            "hs": settings.hs,
            "tp": settings.tp,
            "spectrum": settings.spectrum,
            **({"gamma": settings.gamma} if settings.spectrum == "jonswap" else {}),
        },
        "cylinder.half_length": settings.half_length,  # parameters by their dotted path, as --set names them
        "statistics_window": [settings.t_start, settings.duration],
        "confidence_level": c["confidence_level"],
        "levels": levels.tolist(),
        "bore_wear_rate": c["bore_wear_rate"].tolist(),
        "bore_wear_rate_ci": c["bore_wear_rate_ci"].tolist(),
        "crossing_rate": c["crossing_rate"].tolist(),
        "mean_pressure": np.nan_to_num(c["mean_pressure"]).tolist(),
        "ring_wear_rate": float(c["ring_wear_rate"]),
        "ring_wear_rate_ci": float(c["ring_wear_rate_ci"]),
        "velocity_zero_crossing_rate": float(c["velocity_zero_crossing_rate"]),
        "mean_power": float(c["mean_power"]),
        "mean_cylinder_pressure": float(c["mean_cylinder_pressure"]),
        "wall_seconds": wall,
        "units": {
            "levels": "m",
            "bore_wear_rate": "m/s",
            "crossing_rate": "1/s",
            "mean_pressure": "Pa",
            "ring_wear_rate": "m/s",
            "velocity_zero_crossing_rate": "1/s",
            "mean_power": "W",
            "wall_seconds": "s",
        },
    }
    s["units"].update(blocked_fraction="-", hfo_amplitude_median="m", hfo_cycles_per_blocked_period="-", hfo_peak_omega="rad/s")
    stream = settings.stream()
    s.update(_hfo_summary(c, levels, np.asarray(spectra.psd_frequencies(stream.samples_per_chunk, stream.sample_dt))))
    if "incompressible" in results:
        i = results["incompressible"]
        s["blocked_fraction_incompressible"] = float(i["blocked_fraction"])
        s["mid_stroke_ratio"] = list(mc.band_ratio(c, i, lo=-0.3, hi=0.3))
        near = float(levels[int(np.argmin(np.abs(levels + 0.02)))])  # the level nearest to the paper's X = -0.02 m
        s["ratio_at_minus_0_02"] = list(mc.band_ratio(c, i, lo=near, hi=near))
        s["units"]["blocked_fraction_incompressible"] = "-"
        s["units"].update(
            mid_stroke_ratio="[compressible / incompressible bore wear over |X| <= 0.3 m, 95 % half-width]",
            ratio_at_minus_0_02="[the same at the level nearest to X = -0.02 m, 95 % half-width]",
        )
        s["bore_wear_rate_incompressible"] = i["bore_wear_rate"].tolist()
        s["bore_wear_rate_incompressible_ci"] = i["bore_wear_rate_ci"].tolist()
        s["crossing_rate_incompressible"] = i["crossing_rate"].tolist()
        s["ring_wear_rate_incompressible"] = float(i["ring_wear_rate"])
        s["velocity_zero_crossing_rate_incompressible"] = float(i["velocity_zero_crossing_rate"])
        k = int(np.argmin(np.abs(levels + 0.02)))
        s["paper_comparison"] = {
            "level": float(levels[k]),
            "bore_wear_rate": [float(c["bore_wear_rate"][k]), 1.58e-14],
            "bore_wear_rate_incompressible": [float(i["bore_wear_rate"][k]), 1.07e-14],
            "note": "[ours (Monte Carlo mean), paper] at X = -0.02 m, m/s",
        }
    return s


def _hfo_summary(c: dict, levels, omega) -> dict:
    """The blocked periods and HFO of one :func:`wecjax.montecarlo.monte_carlo` result (the
    compressible model's), as summary.json reports them (:mod:`wecjax.blocked`)."""
    from . import blocked

    above = omega >= HFO_SEARCH_FROM
    peak = float(omega[above][np.argmax(c["psd_blocked"][above])]) if np.any(c["psd_blocked"][above] > 0) else float("nan")
    mid = np.abs(levels) <= 0.3 + 1e-12
    spacing = float(levels[1] - levels[0])
    predicted = blocked.predicted_crossing_rate(c["blocked_entry_rate"], spacing, c["hfo_amplitude_mean"], c["hfo_cycles_per_blocked_period"])
    return {
        "blocked_fraction": float(c["blocked_fraction"]),
        "hfo_amplitude_median": float(c["hfo_amplitude_median"]),
        "hfo_cycles_per_blocked_period": float(c["hfo_cycles_per_blocked_period"]),
        "hfo_peak_omega": peak,
        "hfo": {
            "blocked_period_rate": float(c["blocked_period_rate"]),
            "hfo_amplitude_mean": float(c["hfo_amplitude_mean"]),
            "entry_deceleration_mean": float(c["entry_deceleration_mean"]),
            "entry_amplitude_mean": float(c["entry_amplitude_mean"]),
            "dead_band_mean": float(c["dead_band_mean"]),
            "periods_ended_by_valve": c["blocked_exits"],
            "blocked_crossing_rate_mid": float(np.mean(c["blocked_crossing_rate"][mid])),
            "predicted_blocked_crossing_rate_mid": float(np.mean(np.nan_to_num(predicted)[mid])),
            "crossing_rate_mid": float(np.mean(c["crossing_rate"][mid])),
            "note": (
                "HFO amplitude: largest distance from the oil spring's equilibrium per blocked period, (m + A_inf) |dV/dt| / "
                "(K_fluid + S); entry amplitude: deceleration at entry / omega_n^2; dead band: (P_HP - P_LP) A_p (1 + alpha) / "
                "K_fluid at entry; crossing rates are means over |X| <= 0.3 m, the predicted one from the periods alone "
                "(wecjax.blocked.predicted_crossing_rate); see docs/hfo.md"
            ),
        },
    }


def _write_netcdf(path, results, settings, stream, param_table):
    import xarray as xr

    levels = results["compressible"]["levels"]
    omega = np.asarray(spectra.psd_frequencies(stream.samples_per_chunk, stream.sample_dt))
    data = {}
    for name, r in results.items():
        for key in ("bore_wear_rate", "crossing_rate", "soft_crossing_rate", "soft_bore_wear_rate", "mean_pressure"):
            data[f"{key}_{name}"] = ("level", np.asarray(r[key]))
            if key + "_ci" in r:
                data[f"{key}_ci_{name}"] = ("level", np.asarray(r[key + "_ci"]))
        data[f"bore_wear_rate_per_realization_{name}"] = (("realization_" + name, "level"), r["per_realization"]["bore_wear_rate"])
        for key in ("ring_wear_rate", "velocity_zero_crossing_rate", "mean_power", "mean_cylinder_pressure"):
            data[f"{key}_per_realization_{name}"] = (("realization_" + name,), r["per_realization"][key])
        data[f"psd_{name}"] = ("omega", np.asarray(r["psd"]))
        data[f"psd_blocked_{name}"] = ("omega", np.asarray(r["psd_blocked"]))
        for key in ("blocked_crossing_rate", "blocked_bore_wear_rate"):
            data[f"{key}_{name}"] = ("level", np.asarray(r[key]))
            data[f"{key}_ci_{name}"] = ("level", np.asarray(r[key + "_ci"]))
    ds = xr.Dataset(data, coords={"level": levels, "omega": omega})
    ds.attrs["settings"] = json.dumps(dataclasses.asdict(settings), default=list)
    ds.attrs["parameters"] = json.dumps(param_table)
    ds.attrs["units"] = "level m; wear rates m/s; crossing rates 1/s; pressures Pa; power W; psd m^2 s/rad; omega rad/s"
    ds.to_netcdf(path, engine="h5netcdf")


def _plots(out, results, params, stream):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import pto

    levels = results["compressible"]["levels"]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for name, r in results.items():
        m, h = r["bore_wear_rate"], r["bore_wear_rate_ci"]
        ax.plot(levels, m, label=f"{name} oil")
        ax.fill_between(levels, m - h, m + h, alpha=0.3)
    ax.set(
        xlabel="X [m]",
        ylabel="bore wear rate [m/s]",
        title=f"Bore wear rate, mean and {results['compressible']['confidence_level']:.0%} CI ({results['compressible']['n_realizations']} realizations)",
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "wear_profile.png", dpi=120)
    plt.close(fig)
    if "incompressible" in results:
        c, i = results["compressible"], results["incompressible"]
        fig, (a, b) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
        a.plot(levels, c["crossing_rate"], "s-", ms=3, label="compressible oil")
        a.plot(levels, i["crossing_rate"], "o-", ms=3, label="incompressible oil")
        a.set(ylabel="crossing rate [1/s]")
        a.legend()
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = 100 * (c["bore_wear_rate"] - i["bore_wear_rate"]) / i["bore_wear_rate"]
        b.plot(levels, rel)
        b.axhline(0, color="k", lw=0.5)
        b.set(xlabel="X [m]", ylabel="wear difference [%]")
        fig.tight_layout()
        fig.savefig(out / "compressible_vs_incompressible.png", dpi=120)
        plt.close(fig)
    omega = np.asarray(spectra.psd_frequencies(stream.samples_per_chunk, stream.sample_dt))
    body = params.body
    wmin = float(
        pto.natural_frequency(
            pto.minimum_stiffness_position(params.cylinder),
            params.cylinder,
            params.oil.bulk_modulus,
            body.mass + body.added_mass_inf,
            body.hydrostatic_stiffness,
        )
    )
    fig, ax = plt.subplots(figsize=(8, 4))
    keep = (omega >= HFO_SEARCH_FROM) & (omega <= 25.0)
    c = results["compressible"]
    ax.semilogy(omega[keep], 1e6 * c["psd_blocked"][keep], label="blocked periods only (V gated, over omega^2)")
    ax.semilogy(omega[keep], 1e6 * c["psd"][keep], lw=0.8, alpha=0.7, label="whole record (X, high-passed)")
    ax.axvline(wmin, color="r", lw=0.8, label=f"omega_min = {wmin:.2f} rad/s")
    ax.set(xlabel="omega [rad/s]", ylabel="PSD [mm^2 s/rad]", title="HFO spectrum of X, compressible oil")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "hfo_spectrum.png", dpi=120)
    plt.close(fig)
