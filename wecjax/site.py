"""Lifetime wear at a site: Monte Carlo wear statistics in every sea state, weighted by occurrence.

:func:`run_site` runs one ensemble per sea state of a :class:`wecjax.seastates.SeaStates` (a
scatter diagram, clusters or binned NDBC spectra) and combines them by occurrence:

* annual bore wear profile [m/yr] = T_yr sum_s w_s mean_s(X), with T_yr = 8766 h; its 95 %
  half-width sqrt(sum_s (w_s h_s(X))^2) T_yr from the sea states' own half-widths h_s (the
  sea states are independent, so their variances add);
* annual ring wear [m/yr] the same way; annual energy [MWh/yr] = 8766 h sum_s w_s P_s;
* the years until the peak annual bore wear reaches the wear limit; each sea state's share of
  the wear (at the peak's level) and of the energy.

Above the cut-out height the machine is locked: no wear, no energy, and those hours are
reported. Every sea state's realizations come from its own keys, ``fold_in(PRNGKey(seed), s)``,
so no two sea states share phases. The sea state and the machine are traced inputs of one
compiled ensemble solve, so all parametric sea states share one compile (measured spectra a
second one). Each sea state's sums are saved as soon as they are computed, and a rerun of the
same study resumes from them. Each sea state starts its HP accumulator at the machine's
``hp.initial_pressure`` scaled by (Hm0 / 4.25 m) (9.5 s / Tp) (the pumped flow's scale; the
reference's initial pressure is its operating pressure at Hs = 4.25 m, Tp = 9.5 s), and at
least 1.1 times the pre-charge; the statistics window discards the rest of the transient.

Cost: one ensemble per sea state (the performance page has the time of a 32-state site).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import montecarlo as mc
from .config import BodyFile, reference_config
from .model import Compressible, Incompressible
from .seastates import HOURS_PER_YEAR, SeaStates
from .fused import FusedSolver
from .defaults import SITE
from .fused import loop_kernels_active, presets
from .study import _reusable_batch, _save_batch, _settings_tree

__all__ = [
    "SiteSettings",
    "run_site",
    "SiteError",
    "SECONDS_PER_YEAR",
    "DEFAULT_WEAR_LIMIT",
    "start_scale",
    "initial_hp_pressure",
    "sea_state_keys",
    "sea_state_sums",
    "sea_state_result",
]

SECONDS_PER_YEAR = HOURS_PER_YEAR * 3600.0
# [m]: the ISO 286 H9 tolerance band of the reference's 160 mm bore (0.100 mm); a bore worn
# deeper than its tolerance no longer holds the seal's design fit.
DEFAULT_WEAR_LIMIT = SITE["wear_limit"]
REFERENCE_SEA = (4.25, 9.5)  # the sea state the machine's hp.initial_pressure belongs to


class SiteError(ValueError):
    """A site study that cannot run as asked (the message says why and what to do)."""


@dataclasses.dataclass(frozen=True)
class SiteSettings:
    """What a site study computes, besides its sea states.

    The defaults are :data:`wecjax.defaults.SITE`'s.

    Attributes:
        realizations: realizations per sea state.
        duration: simulated time per realization [s], as ``wecjax run``.
        t_start: statistics start [s].
        chunk: streaming chunk [s].
        seed: the master seed; sea state s uses ``fold_in(PRNGKey(seed), s)``.
        cut_out_hs: None (never locked) or the Hm0 [m] above which the machine is locked.
        wear_limit: bore wear depth [m] that ends the cylinder's life.
        level_spacing: spacing of the bore levels [m].
        model: "compressible" or "incompressible".
        overrides: ((dotted path, value), ...) on the reference machine.
        body: your own buoy (:class:`wecjax.config.BodyFile`), or None for the paper's hemisphere.
    """

    realizations: int = SITE["realizations"]
    duration: float = SITE["duration"]
    t_start: float = SITE["t_start"]
    chunk: float = SITE["chunk"]
    seed: int = SITE["seed"]
    cut_out_hs: float | None = SITE["cut_out_hs"]
    wear_limit: float = SITE["wear_limit"]
    level_spacing: float = 0.02
    model: str = SITE["model"]
    overrides: tuple = ()
    body: BodyFile | None = None

    def __post_init__(self):
        if self.realizations < 1:
            raise SiteError(f"realizations must be >= 1, got {self.realizations}")
        if not 0 <= self.t_start < self.duration:
            raise SiteError(f"need 0 <= t_start < duration, got t_start = {self.t_start}, duration = {self.duration}")
        if self.cut_out_hs is not None and not self.cut_out_hs > 0:
            raise SiteError(f"cut_out_hs must be positive, got {self.cut_out_hs}")
        if not self.wear_limit > 0:
            raise SiteError(f"wear_limit must be positive, got {self.wear_limit}")
        if self.model not in ("compressible", "incompressible"):
            raise SiteError(f"model must be 'compressible' or 'incompressible', got {self.model!r}")

    def params(self):
        return reference_config(body=self.body, overrides=dict(self.overrides))

    def stream(self) -> mc.StreamSettings:
        return mc.StreamSettings(duration=self.duration, t_start=self.t_start, chunk=self.chunk)


def _fingerprint(settings: SiteSettings, states: SeaStates) -> str:
    fields = {
        "settings": dataclasses.asdict(settings),
        "sea_states": states.table(),
        "spectrum": [states.spectrum, states.gamma],
        "body_sha256": None if settings.body is None else settings.body.digest(),
        "spectra": None if states.spectra is None else hashlib.sha256(np.asarray(states.spectra).tobytes()).hexdigest(),
        "solver": _settings_tree(presets.for_model(settings.model, settings.stream().rtol)),
        "loop_kernels": loop_kernels_active(),  # they move results by rounding (wecjax.fused.xla)
        "sums": sorted(mc.sums_to_arrays(mc._zeros(1, 1))),
    }
    return hashlib.sha256(json.dumps(fields, sort_keys=True, default=list).encode()).hexdigest()[:16]


def start_scale(hm0, tp):
    """(Hm0 / 4.25 m)(9.5 s / Tp): how a sea state scales the HP accumulator's start (the
    pumped flow's scale; see the module docstring). Works on arrays."""
    return (hm0 / REFERENCE_SEA[0]) * (REFERENCE_SEA[1] / tp)


def initial_hp_pressure(params, scale):
    """The HP accumulator's start [Pa] in a sea state of :func:`start_scale` ``scale``: the
    machine's ``hp.initial_pressure`` times it, and at least 1.1 times the pre-charge
    (differentiable; ``scale`` may be traced)."""
    return jnp.maximum(params.hp.initial_pressure * scale, 1.1 * params.hp.precharge_pressure)


def sea_state_keys(seed: int, s: int, realizations: int) -> jax.Array:
    """The realizations' keys of sea state ``s``: split(fold_in(PRNGKey(seed), s))."""
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), int(s)), realizations)


def simulated_fraction(sea, omega_min: float = 0.25, omega_max: float = 2.5) -> float:
    """The share of a sea state's m0 inside the realizations' band [omega_min, omega_max)."""
    w = np.geomspace(0.02, 30.0, 20000)
    s = np.asarray(sea.density(w))
    inside = (w >= omega_min) & (w < omega_max)
    total = np.trapezoid(s, w)
    return float(np.trapezoid(np.where(inside, s, 0.0), w) / total) if total > 0 else float("nan")


def sea_state_sums(params, settings: SiteSettings, states: SeaStates, i: int, levels, solver=None) -> dict:
    """The streaming sums of sea state ``i`` for the machine ``params`` (its HP accumulator
    started as :func:`initial_hp_pressure` says), as :func:`wecjax.montecarlo.sums_to_arrays`
    arrays. ``solver``: a :class:`wecjax.fused.FusedSolver` or a diffrax solver; None for the
    fused solver ``wecjax run`` uses for ``settings.model``."""
    import equinox as eqx

    scale = start_scale(float(states.hm0[i]), float(states.tp[i]))
    params = eqx.tree_at(lambda p: p.hp.initial_pressure, params, initial_hp_pressure(params, scale))
    keys = sea_state_keys(settings.seed, i, settings.realizations)
    model = Compressible() if settings.model == "compressible" else Incompressible()
    solver = presets.for_model(settings.model, settings.stream().rtol) if solver is None else solver
    n = jax.local_device_count()
    shard = isinstance(solver, FusedSolver) and n > 1 and settings.realizations % n == 0
    run = mc.sharded_ensemble_statistics if shard else mc.ensemble_statistics
    sums = run(params, states.sea(i), keys, levels, model=model, settings=settings.stream(), solver=solver)
    return mc.sums_to_arrays(jax.device_get(sums))


def sea_state_result(sums: mc.WearSums, levels) -> dict:
    """A sea state's ensemble statistics (:func:`wecjax.montecarlo.monte_carlo`) from its sums,
    with ``failures``: {reason: count} of its failed realizations."""
    result = mc.monte_carlo(sums, levels)
    result["failures"] = _failures(sums.result)
    return result


def _failures(codes) -> dict:
    """{reason: count} of the failed realizations' result codes (:class:`wecjax.SimulationResult`)."""
    from .simulate import SimulationResult

    codes = np.asarray(codes)
    return {SimulationResult(int(c)).name.lower(): int(np.sum(codes == c)) for c in np.unique(codes) if c != 0}


def _prepare(out: Path, settings: SiteSettings, states: SeaStates) -> None:
    (out / "sea_states").mkdir(parents=True, exist_ok=True)
    meta_path = out / "site.json"
    meta = {"fingerprint": _fingerprint(settings, states), "settings": dataclasses.asdict(settings), "sea_states": states.table(), "source": states.source}
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text())
        except (OSError, ValueError) as err:
            raise SiteError(f"{meta_path} is not a readable site-study record ({err}); delete it or choose another --out folder") from None
        if not isinstance(old, dict) or old.get("fingerprint") != meta["fingerprint"]:
            raise SiteError(f"{out} holds a site study with other settings or sea states; choose another --out folder or delete it")
    meta_path.write_text(json.dumps(meta, indent=1, default=list))


def _sea_state_task(settings: SiteSettings, states: SeaStates, i: int, levels) -> dict:
    """One sea state as a self-contained task (for Dask workers)."""
    jax.config.update("jax_enable_x64", True)
    return sea_state_sums(settings.params(), settings, states, i, levels)


def run_site(states: SeaStates, settings: SiteSettings, out, *, progress=None, client=None) -> dict:
    """Run (or resume) the site study; write summary.json, results.nc and the figures under
    ``out``; return the summary dict. ``progress`` gets one line per sea state. ``client``: a
    ``dask.distributed.Client``; the missing sea states then run as tasks on its workers (each
    saved as soon as it arrives; the results do not depend on the number of workers)."""
    progress = progress or (lambda message: None)
    out = Path(out)
    _prepare(out, settings, states)
    params = settings.params()
    levels = mc.default_levels(params, settings.level_spacing)
    locked = np.array([settings.cut_out_hs is not None and h > settings.cut_out_hs for h in states.hm0])
    start = time.perf_counter()

    def label(i):
        return f"sea state {i + 1}/{len(states)} (Hm0 {states.hm0[i]:.2f} m, Te {states.te[i]:.2f} s, weight {states.weights[i]:.2%})"

    def path(i):
        return out / "sea_states" / f"{i:04d}.npz"

    data, todo = {}, []
    for i in range(len(states)):
        if locked[i]:
            progress(f"{label(i)}: above the cut-out, locked")
            continue
        data[i] = _reusable_batch(path(i), progress)
        if data[i] is None:
            todo.append(i)
        else:
            progress(f"{label(i)}: reused from {path(i).name}")
    if client is None:
        for i in todo:
            t0 = time.perf_counter()
            arrays = sea_state_sums(params, settings, states, i, levels)
            _save_batch(path(i), arrays)
            data[i] = mc.sums_from_arrays(arrays)
            progress(f"{label(i)}: {time.perf_counter() - t0:.0f} s ({time.perf_counter() - start:.0f} s elapsed)")
    elif todo:
        from dask.distributed import as_completed

        futures = {client.submit(_sea_state_task, settings, states, i, levels, pure=False): i for i in todo}
        progress(f"{len(todo)} sea states submitted to {len(client.scheduler_info().get('workers', {}))} Dask workers")
        for future in as_completed(futures):
            i = futures[future]
            arrays = future.result()
            _save_batch(path(i), arrays)
            data[i] = mc.sums_from_arrays(arrays)
            progress(f"{label(i)}: done ({time.perf_counter() - start:.0f} s elapsed)")
    results = {}
    for i, d in sorted(data.items()):
        results[i] = sea_state_result(d, levels)
        if results[i]["failures"]:
            progress(
                f"warning: {label(i)}: {results[i]['n_failed']} of {settings.realizations} realizations failed and are left out of "
                f"its statistics ({', '.join(f'{k}: {v}' for k, v in results[i]['failures'].items())}); its wear is then biased "
                "low: consider a cut-out below this Hm0 (--cut-out-hs)"
            )
    summary = combine(states, settings, results, levels, locked)
    summary["wall_seconds"] = time.perf_counter() - start
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    from . import site_report

    site_report.write_netcdf(out / "results.nc", summary, results, states, settings)
    site_report.plots(out, summary, states)
    return summary


def combine(states: SeaStates, settings: SiteSettings, results: dict, levels, locked) -> dict:
    """The occurrence-weighted annual figures from each sea state's ensemble statistics."""
    w = np.asarray(states.weights, float)
    bore = np.zeros(len(levels))
    bore_var = np.zeros(len(levels))
    ring = ring_var = energy = energy_var = 0.0
    rows = []
    for i in range(len(states)):
        row = dict(hm0=float(states.hm0[i]), te=float(states.te[i]), tp=float(states.tp[i]), weight=float(w[i]), cut_out=bool(locked[i]))
        if states.hours is not None:
            row["hours"] = float(states.hours[i])
        if i in results:
            r = results[i]
            bore += w[i] * r["bore_wear_rate"]
            bore_var += (w[i] * r["bore_wear_rate_ci"]) ** 2
            ring += w[i] * float(r["ring_wear_rate"])
            ring_var += (w[i] * float(r["ring_wear_rate_ci"])) ** 2
            energy += w[i] * float(r["mean_power"])
            energy_var += (w[i] * float(r["mean_power_ci"])) ** 2
            k = int(np.argmax(r["bore_wear_rate"]))
            row.update(
                bore_wear_peak=float(r["bore_wear_rate"][k]),
                bore_wear_peak_position=float(levels[k]),
                ring_wear_rate=float(r["ring_wear_rate"]),
                mean_power=float(r["mean_power"]),
                mean_power_ci=float(r["mean_power_ci"]),
                mean_hp_pressure=float(r["mean_hp_pressure"]),
                n_realizations=int(r["n_realizations"]),
                n_failed=int(r["n_failed"]),
                failures=r["failures"],
                simulated_m0_fraction=simulated_fraction(states.sea(i)),
            )
        else:
            row.update(bore_wear_peak=0.0, ring_wear_rate=0.0, mean_power=0.0)
        rows.append(row)
    annual = SECONDS_PER_YEAR * bore
    annual_ci = SECONDS_PER_YEAR * np.sqrt(bore_var)
    k = int(np.argmax(annual))
    for i, row in enumerate(rows):
        row["share_of_bore_wear"] = float(w[i] * results[i]["bore_wear_rate"][k] / bore[k]) if i in results and bore[k] > 0 else 0.0
        row["share_of_energy"] = float(w[i] * results[i]["mean_power"] / energy) if i in results and energy > 0 else 0.0
    hours_known = states.hours is not None
    return {
        "n_sea_states": len(states),
        "n_simulated": len(results),
        "source": states.source,
        "hours": float(np.sum(states.hours)) if hours_known else HOURS_PER_YEAR,
        "hours_note": "hours of measurement behind the sea states" if hours_known else "one year (the weights are fractions of it)",
        "mean_hm0": float(np.sum(w * states.hm0)),
        "mean_te": float(np.sum(w * states.te)),
        "levels": np.asarray(levels).tolist(),
        "annual_bore_wear_rate": annual.tolist(),
        "annual_bore_wear_rate_ci": annual_ci.tolist(),
        "peak_annual_bore_wear": float(annual[k]),
        "peak_annual_bore_wear_ci": float(annual_ci[k]),
        "peak_position": float(levels[k]),
        "annual_ring_wear": SECONDS_PER_YEAR * ring,
        "annual_ring_wear_ci": SECONDS_PER_YEAR * float(np.sqrt(ring_var)),
        "annual_energy_mwh": HOURS_PER_YEAR * energy / 1e6,
        "annual_energy_mwh_ci": HOURS_PER_YEAR * float(np.sqrt(energy_var)) / 1e6,
        "wear_limit": settings.wear_limit,
        "years_to_wear_limit": float(settings.wear_limit / annual[k]) if annual[k] > 0 else float("inf"),
        "cut_out_hs": settings.cut_out_hs,
        "cut_out_hours": float(HOURS_PER_YEAR * np.sum(w[locked])),
        "n_failed": int(sum(results[i]["n_failed"] for i in results)),
        "model": settings.model,
        "sea_states": rows,
        "units": {
            "hours": "h",
            "mean_hm0": "m",
            "mean_te": "s",
            "levels": "m",
            "annual_bore_wear_rate": "m/yr",
            "peak_annual_bore_wear": "m/yr",
            "peak_position": "m",
            "annual_ring_wear": "m/yr",
            "annual_energy_mwh": "MWh/yr",
            "wear_limit": "m",
            "years_to_wear_limit": "yr",
            "cut_out_hs": "m",
            "cut_out_hours": "h/yr",
            "sea_states": "hm0 m, te/tp s, bore_wear_peak m/s at its own peak level, ring_wear_rate m/s, mean_power W",
            "ci": "95 % half-widths; the sea states' variances added (independent ensembles)",
        },
    }
