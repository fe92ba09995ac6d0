"""When does oil compressibility raise bore wear near mid-stroke, and by how much (issue 38).

The paper's headline (Fig. 16): compressible/incompressible bore wear of about 1.48 at
X = -0.02 m, from the HFO in blocked periods. This study measures, with paired 95 % intervals
(the same wave keys for both models), the mid-stroke ratio (bore wear averaged over
|X| <= 0.3 m, compressible over incompressible) and the ratio at X = -0.02 m:

* ``hypotheses``: one factor at a time at the reference sea state (Hs = 4.25 m, Tp = 9.5 s),
  each with the blocked-period figures that explain it (wecjax.blocked);
* ``map``: PTO force level x bulk modulus at Hs = 4.25 m and 1.5 m. The force level is
  F_m = A_p (mean P_HP - mean P_LP), set through the generator damping R_g (the HP accumulator's
  pre-charge and initial pressure follow a pilot run's mean HP pressure, so every machine starts
  near its operating point), and reported against F_m,opt, the force of the power-optimal R_g
  of the incompressible model in that sea state (Falcao 2007), found on the same grid. Two
  comparison protocols: ``same_machine`` (both models with the same parameters) and
  ``same_hp_pressure`` (the incompressible model's R_g rescaled so that its mean pressure
  difference P_HP - P_LP, hence its force level, is the compressible one's; each cell's
  ``hp_pressure_mismatch`` is what is left of the difference).

Every cell is a Monte Carlo run of its own, recorded under experiments/records/hfo_study/ (one
JSON file per cell, named by a hash of what defines it) and reused when present, so an
interrupted study resumes and ``--quick`` reads the full study's cells. ``--quick`` recomputes
four hypotheses at 4 x 700 s (statistics from 200 s), each beside its recorded ratio
(``recorded_ratio_mid``), and reports the recorded rest.

    python experiments/hfo_study.py --json [--quick] [--part hypotheses|map|all]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

from wecjax.fused import request_loop_kernels

request_loop_kernels()  # before JAX starts: the fused solver's loops as one kernel each, as wecjax run

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", 2)

import numpy as np  # noqa: E402

import wecjax  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402
from wecjax.fused import presets  # noqa: E402
from wecjax.config import reference_config  # noqa: E402

RECORDS = Path(__file__).resolve().parent / "records" / "hfo_study"
PAPER_RATIO = 1.58e-14 / 1.07e-14  # Fig. 15 at X = -0.02 m
FULL = dict(n=16, duration=1500.0, t_start=500.0)
QUICK = dict(n=4, duration=700.0, t_start=200.0)
PILOT = dict(n=4, duration=600.0, t_start=300.0)  # the run that finds a machine's operating HP pressure
R_G = 20.0  # the reference generator damping [N m s/rad]
R_G_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
BULK_MODULI = (0.5e9, 0.7e9, 1.0e9, 1.4e9, 1.8e9)
SEAS = ((4.25, 9.5), (1.5, 9.5))

# One factor at a time at the reference sea state: (name, dotted-path overrides, run options).
HYPOTHESES = [
    ("reference", {}, {}),
    ("heavy PTO (R_g x 2)", {"motor.generator_damping": 40.0}, {"pilot": True}),
    ("light PTO (R_g x 0.5)", {"motor.generator_damping": 10.0}, {"pilot": True}),
    ("bulk modulus 1.0e9 (Table 1's)", {"oil.bulk_modulus": 1.0e9}, {}),
    ("bulk modulus 1.0e9, heavy PTO", {"oil.bulk_modulus": 1.0e9, "motor.generator_damping": 40.0}, {"pilot": True}),
    ("no seal friction", {"friction.coulomb": 0.0, "friction.stribeck": 0.0, "friction.viscous": 0.0}, {}),
    ("seal friction x 5", {"friction.coulomb": 5e3, "friction.stribeck": 2.5e3, "friction.viscous": 5e3}, {}),
    ("valve diameter x 0.5", {"valve.diameter": 0.025}, {}),
    ("valve diameter x 2", {"valve.diameter": 0.1}, {}),
    ("accumulators x 0.3", {"hp.gas_volume": 0.9, "lp.gas_volume": 0.9}, {}),
    ("solver tolerance 1e-8", {}, {"rtol": 1e-8}),
    ("bore levels every 0.01 m", {}, {"spacing": 0.01}),
    ("0.1 % entrained air", {"oil.air_fraction": 0.001}, {}),
    ("1 % entrained air", {"oil.air_fraction": 0.01}, {}),
    ("1 % entrained air, heavy PTO", {"oil.air_fraction": 0.01, "motor.generator_damping": 40.0}, {"pilot": True}),
    ("check-valve dynamics (10 ms, cracking 0.1 MPa)", {}, {"variant": "valve_dynamics"}),
    ("check-valve dynamics, heavy PTO", {"motor.generator_damping": 40.0}, {"variant": "valve_dynamics", "pilot": True}),
    ("paper's eq. 21 as printed (V_B sign)", {}, {"variant": "as_printed"}),
]
AIR_FRACTIONS = (0.001, 0.01)  # the map's entrained-air column, at beta = 1.4e9

# The compressible model's variants (wecjax.model) and the fused solver each runs with.
VARIANTS = {
    "compressible": (wecjax.Compressible, "compressible"),
    "as_printed": (wecjax.CompressibleAsPrinted, "compressible"),
    "valve_dynamics": (wecjax.CompressibleValveDynamics, "incompressible"),  # Kvaerno3: Kvaerno4's steps fail on its seats
    "incompressible": (wecjax.Incompressible, "incompressible"),
}
QUICK_HYPOTHESES = ("reference", "heavy PTO (R_g x 2)", "bulk modulus 1.0e9 (Table 1's)", "no seal friction")


def _key(spec: dict) -> str:
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


def _band(levels, lo, hi):
    return (levels >= lo - 1e-9) & (levels <= hi + 1e-9)


def record(hs, tp, overrides, model, *, n, duration, t_start, rtol=1e-6, spacing=0.02, seed=0) -> tuple[dict, dict, Path]:
    """What defines a run (its overrides as the model reads them: rigid oil ignores the oil's
    compressibility), the spec it is recorded under, and the record's path."""
    if model == "incompressible":  # rigid oil: its compressibility enters neither its motion nor its wear
        overrides = {k: v for k, v in overrides.items() if k not in ("oil.bulk_modulus", "oil.air_fraction")}
    spec = dict(
        hs=hs,
        tp=tp,
        overrides={k: float(v) for k, v in sorted(overrides.items())},
        model=model,
        n=n,
        duration=duration,
        t_start=t_start,
        rtol=rtol,
        spacing=spacing,
        seed=seed,
        version=1,
    )
    return overrides, spec, RECORDS / f"{_key(spec)}.json"


def run_cell(hs, tp, overrides, model, *, n, duration, t_start, rtol=1e-6, spacing=0.02, seed=0, refresh=False, log=print) -> dict:
    """One Monte Carlo run (recorded): ensemble statistics of ``model`` (a key of
    :data:`VARIANTS`) on the reference machine with ``overrides`` (dotted paths). ``refresh``:
    compute it even if recorded, without overwriting the record, and return both
    (``recorded``: the record's paired-ratio inputs) so that a rerun can be checked against it."""
    overrides, spec, path = record(hs, tp, overrides, model, n=n, duration=duration, t_start=t_start, rtol=rtol, spacing=spacing, seed=seed)
    if path.exists() and not refresh:
        return json.loads(path.read_text())
    t0 = time.perf_counter()
    params = reference_config(overrides=overrides)
    levels = mc.default_levels(params, spacing)
    settings = mc.StreamSettings(duration=duration, t_start=t_start, rtol=rtol, atol=rtol)
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    cls, solver_of = VARIANTS[model]
    solver, m = presets.for_model(solver_of, rtol), cls()
    sea = wecjax.SeaState(hs=hs, tp=tp)
    if n % jax.local_device_count() == 0:
        sums = mc.sharded_ensemble_statistics(params, sea, keys, levels, model=m, settings=settings, solver=solver)
    else:
        sums = mc.ensemble_statistics(params, sea, keys, levels, model=m, settings=settings, solver=solver)
    r = mc.monte_carlo(jax.device_get(sums), levels)
    mid, at = _band(levels, -0.3, 0.3), _band(levels, -0.02, -0.02)
    wear = np.asarray(r["per_realization"]["bore_wear_rate"])
    rows = np.full((n, 2), np.nan)
    rows[np.flatnonzero(r["good"])] = np.stack([wear[:, mid].mean(axis=1), wear[:, at].mean(axis=1)], axis=1)
    area = float(params.cylinder.piston_area)
    rec = dict(
        spec=spec,
        n_failed=r["n_failed"],
        seconds=time.perf_counter() - t0,
        per_realization_mid=rows[:, 0].tolist(),
        per_realization_at=rows[:, 1].tolist(),
        per_realization_peak=_per_good(r, wear.max(axis=1), n).tolist(),
        mean_hp_pressure=float(r["mean_hp_pressure"]),
        mean_lp_pressure=float(r["mean_lp_pressure"]),
        force_level=area * float(r["mean_hp_pressure"] - r["mean_lp_pressure"]),
        mean_power=float(r["mean_power"]),
        mean_power_ci=float(r["mean_power_ci"]),
        blocked_fraction=float(r["blocked_fraction"]),
        blocked_period_rate=float(r["blocked_period_rate"]),
        hfo_amplitude_median=float(r["hfo_amplitude_median"]),
        hfo_amplitude_mean=float(r["hfo_amplitude_mean"]),
        hfo_cycles_per_blocked_period=float(np.nan_to_num(r["hfo_cycles_per_blocked_period"])),
        entry_amplitude_mean=float(r["entry_amplitude_mean"]),
        entry_deceleration_mean=float(r["entry_deceleration_mean"]),
        dead_band_mean=float(r["dead_band_mean"]),
        blocked_exits=r["blocked_exits"],
        crossing_rate_mid=float(r["crossing_rate"][mid].mean()),
        blocked_crossing_rate_mid=float(r["blocked_crossing_rate"][mid].mean()),
        blocked_entry_rate_mid=float(r["blocked_entry_rate"][mid].mean()),
        velocity_zero_crossing_rate=float(r["velocity_zero_crossing_rate"]),
        levels=levels.tolist(),
        bore_wear_rate=[float(f"{v:.5g}") for v in r["bore_wear_rate"]],
        crossing_rate=[float(f"{v:.5g}") for v in r["crossing_rate"]],
        blocked_crossing_rate=[float(f"{v:.5g}") for v in r["blocked_crossing_rate"]],
        blocked_entry_rate=[float(f"{v:.5g}") for v in r["blocked_entry_rate"]],
    )
    if refresh and path.exists():
        rec["recorded"] = json.loads(path.read_text())
    else:
        RECORDS.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rec, indent=0))
    log(
        f"  {model:>14s} hs={hs} {overrides} n={n} x {duration:.0f} s: {rec['seconds']:.0f} s, "
        f"F_m {rec['force_level'] / 1e3:.0f} kN, blocked {rec['blocked_fraction']:.2f}"
    )
    return rec


def _per_good(r, values, n):
    out = np.full(n, np.nan)
    out[np.flatnonzero(r["good"])] = values
    return out


def paired(c: dict, i: dict, key: str):
    """(ratio, 95 % half-width) of compressible over incompressible, paired by realization."""
    a, b = np.asarray(c[key], float), np.asarray(i[key], float)
    ok = np.isfinite(a) & np.isfinite(b)
    return mc.paired_ratio(a[ok], b[ok])


def operating(hs, tp, overrides, size, log) -> dict:
    """``overrides`` with the HP accumulator started at the mean HP pressure of a pilot run of
    the incompressible model (4 x 600 s), and pre-charged at a third of it as the reference is."""
    pilot = run_cell(hs, tp, overrides, "incompressible", **PILOT, log=log)
    p = pilot["mean_hp_pressure"]
    return {**overrides, "hp.initial_pressure": p, "hp.precharge_pressure": p / 3.0}


def compare(
    hs, tp, overrides, size, *, rtol=1e-6, spacing=0.02, protocol="same_machine", pilot=False, variant="compressible", refresh=False, log=print
) -> dict:
    """Both models on one machine; the paired ratios and the compressible model's HFO figures."""
    if pilot:
        overrides = operating(hs, tp, overrides, size, log)
    c = run_cell(hs, tp, overrides, variant, **size, rtol=rtol, spacing=spacing, refresh=refresh, log=log)
    i = run_cell(hs, tp, overrides, "incompressible", **size, rtol=rtol, spacing=spacing, refresh=refresh, log=log)
    if protocol == "same_hp_pressure":
        # Rescale the incompressible machine's R_g until the mean pressure differences P_HP - P_LP
        # (the force level) agree to 1 % (at most five runs): first by their ratio (the motor flow
        # D_m^2 dP / R_g balances the pumped flow), then by the secant of log dP in log R_g
        # (a heavier PTO pumps less, so dP grows more slowly than R_g), each run started at the
        # target pressure.
        target = c["mean_hp_pressure"] - c["mean_lp_pressure"]
        points = [(overrides.get("motor.generator_damping", R_G), i["mean_hp_pressure"] - i["mean_lp_pressure"])]
        for _ in range(5):
            if abs(target / (i["mean_hp_pressure"] - i["mean_lp_pressure"]) - 1.0) < 0.01:
                break
            slope = 1.0
            if len(points) > 1:
                (g0, p0), (g1, p1) = points[-2:]
                slope = float(np.clip(np.log(p1 / p0) / np.log(g1 / g0), 0.1, 2.0))
            r_g = points[-1][0] * (target / points[-1][1]) ** (1.0 / slope)
            adj = {
                **overrides,
                "motor.generator_damping": r_g,
                "hp.initial_pressure": c["mean_hp_pressure"],
                "hp.precharge_pressure": c["mean_hp_pressure"] / 3.0,
            }
            i = run_cell(hs, tp, adj, "incompressible", **size, rtol=rtol, spacing=spacing, log=log)
            points.append((r_g, i["mean_hp_pressure"] - i["mean_lp_pressure"]))
    mid, mid_ci = paired(c, i, "per_realization_mid")
    at, at_ci = paired(c, i, "per_realization_at")
    extra = {}
    if "recorded" in c and "recorded" in i:  # a recomputation: the recorded run's ratio beside it
        extra["recorded_ratio_mid"] = paired(c["recorded"], i["recorded"], "per_realization_mid")[0]
    return dict(
        **extra,
        ratio_mid=mid,
        ratio_mid_ci=mid_ci,
        ratio_at_minus_0_02=at,
        ratio_at_minus_0_02_ci=at_ci,
        compressible=c,
        incompressible=i,
        hp_pressure_mismatch=(c["mean_hp_pressure"] - c["mean_lp_pressure"]) / (i["mean_hp_pressure"] - i["mean_lp_pressure"]) - 1.0,
    )


def mechanism(c: dict, i: dict) -> dict:
    """What explains a cell's ratio, over |X| <= 0.3 m: the clipping number chi = 2 A_entry / D
    (the HFO's first swing against the dead band: above 1 a valve opens within the first swing),
    the crossing rate inside blocked periods against its prediction from the periods alone
    (:func:`wecjax.blocked.predicted_crossing_rate`), the crossing excess over the incompressible
    model and the ratio of the mean sealed pressure at the crossings (wear = k t_R P_bar kappa)."""
    from wecjax import blocked

    levels = np.asarray(c["levels"])
    mid = _band(levels, -0.3, 0.3)
    spacing = float(levels[1] - levels[0])
    predicted = blocked.predicted_crossing_rate(c["blocked_entry_rate_mid"], spacing, c["hfo_amplitude_mean"], c["hfo_cycles_per_blocked_period"])

    def sealed(r):  # mean sealed pressure at the crossings of the band [Pa], from wear = k t_R P_bar kappa
        return np.sum(np.asarray(r["bore_wear_rate"])[mid]) / (1e-18 * 3e-3 * np.sum(np.asarray(r["crossing_rate"])[mid]))

    return dict(
        clipping=2 * c["entry_amplitude_mean"] / c["dead_band_mean"],
        blocked_crossing_rate_mid=c["blocked_crossing_rate_mid"],
        predicted_blocked_crossing_rate_mid=float(predicted),
        crossing_rate_mid=c["crossing_rate_mid"],
        crossing_rate_mid_incompressible=i["crossing_rate_mid"],
        sealed_pressure_ratio_mid=float(sealed(c) / sealed(i)),
    )


def _brief(rec: dict) -> dict:
    keys = (
        "blocked_fraction",
        "blocked_period_rate",
        "hfo_amplitude_median",
        "hfo_cycles_per_blocked_period",
        "entry_amplitude_mean",
        "dead_band_mean",
        "crossing_rate_mid",
        "blocked_crossing_rate_mid",
        "blocked_entry_rate_mid",
        "mean_hp_pressure",
        "force_level",
        "mean_power",
        "blocked_exits",
    )
    return {k: rec[k] for k in keys}


def hypotheses(quick: bool, log) -> list[dict]:
    out = []
    for name, overrides, options in HYPOTHESES:
        size = QUICK if quick and name in QUICK_HYPOTHESES else FULL
        if quick and name not in QUICK_HYPOTHESES and not _recorded(overrides, options, size):
            continue
        res = compare(4.25, 9.5, overrides, size, refresh=quick and name in QUICK_HYPOTHESES, log=log, **options)
        c = res["compressible"]
        out.append(
            dict(
                name=name,
                parameters={**overrides, **({"model": options["variant"]} if "variant" in options else {})},
                ratio_mid=res["ratio_mid"],
                ratio_mid_ci=res["ratio_mid_ci"],
                ratio_at_minus_0_02=res["ratio_at_minus_0_02"],
                ratio_at_minus_0_02_ci=res["ratio_at_minus_0_02_ci"],
                blocked_fraction=c["blocked_fraction"],
                hfo_amplitude_median=c["hfo_amplitude_median"],
                n_realizations=size["n"],
                duration=size["duration"],
                compressible=_brief(c),
                incompressible=_brief(res["incompressible"]),
                hp_pressure_mismatch=res["hp_pressure_mismatch"],
                **({"recorded_ratio_mid": res["recorded_ratio_mid"]} if "recorded_ratio_mid" in res else {}),
            )
        )
    return out


def _recorded(overrides, options, size) -> bool:
    """Whether a hypothesis's compressible cell is on record (``--quick`` reports only those)."""
    if options.get("pilot"):
        if not record(4.25, 9.5, overrides, "incompressible", **PILOT)[2].exists():
            return False
        overrides = operating(4.25, 9.5, overrides, size, lambda m: None)
    return record(4.25, 9.5, overrides, options.get("variant", "compressible"), **size, rtol=options.get("rtol", 1e-6), spacing=options.get("spacing", 0.02))[
        2
    ].exists()


def force_map(quick: bool, log) -> tuple[list[dict], dict]:
    """The map's cells and, per sea state, the power-optimal force F_m,opt."""
    size = QUICK if quick else FULL
    cells, optimum = [], {}
    for hs, tp in SEAS:
        machines = {f: operating(hs, tp, {"motor.generator_damping": R_G * f}, size, log) for f in R_G_FACTORS}
        power = {f: run_cell(hs, tp, machines[f], "incompressible", **size, log=log) for f in R_G_FACTORS}
        best = max(R_G_FACTORS, key=lambda f: power[f]["mean_power"])
        optimum[hs] = dict(
            generator_damping=R_G * best,
            force_level=power[best]["force_level"],
            mean_power=power[best]["mean_power"],
            sweep=[dict(generator_damping=R_G * f, force_level=power[f]["force_level"], mean_power=power[f]["mean_power"]) for f in R_G_FACTORS],
        )
        for f in R_G_FACTORS:
            oils = [{"oil.bulk_modulus": beta} for beta in BULK_MODULI] + [{"oil.air_fraction": x} for x in AIR_FRACTIONS]
            for oil in oils:
                for protocol in ("same_machine", "same_hp_pressure"):
                    res = compare(hs, tp, {**machines[f], **oil}, size, protocol=protocol, log=log)
                    c = res["compressible"]
                    cells.append(
                        dict(
                            force_level=c["force_level"] / optimum[hs]["force_level"],
                            force=c["force_level"],
                            generator_damping=R_G * f,
                            bulk_modulus=oil.get("oil.bulk_modulus", 1.4e9),
                            air_fraction=oil.get("oil.air_fraction", 0.0),
                            hs=hs,
                            protocol=protocol,
                            ratio_mid=res["ratio_mid"],
                            ratio_mid_ci=res["ratio_mid_ci"],
                            ratio_at_minus_0_02=res["ratio_at_minus_0_02"],
                            ratio_at_minus_0_02_ci=res["ratio_at_minus_0_02_ci"],
                            blocked_fraction=c["blocked_fraction"],
                            hfo_amplitude_median=c["hfo_amplitude_median"],
                            hfo_cycles_per_blocked_period=c["hfo_cycles_per_blocked_period"],
                            dead_band_mean=c["dead_band_mean"],
                            entry_amplitude_mean=c["entry_amplitude_mean"],
                            mean_power=c["mean_power"],
                            mean_power_incompressible=res["incompressible"]["mean_power"],
                            hp_pressure_mismatch=res["hp_pressure_mismatch"],
                            **mechanism(c, res["incompressible"]),
                        )
                    )
    return cells, optimum


SIZE_LENGTHS = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
SIZE_MACHINES = (
    ("reference force (R_g = 20 at L = 2.5 m)", 1.0, 1.4e9),
    ("heavy PTO (R_g = 160 at L = 2.5 m)", 8.0, 1.4e9),
    ("heavy PTO, beta = 0.7e9", 8.0, 0.7e9),
    ("the paper preset (R_g = 189 at L = 2.5 m, 1.0 GPa)", "paper", None),
)


def size_sweep(log) -> list[dict]:
    """The paper's second claim (Section 4): bore wear against the cylinder's half length L at
    fixed volume and machinery force (wecjax.config.resize_cylinder(keep="force"): R_g by
    (A_p,ref / A_p)^2 and the HP pressures by A_p,ref / A_p, the end stop 0.5 m inside the
    cylinder end), for the reference force and the map's heavy-PTO side, both models, 16 x
    1500 s, and for the paper preset (wecjax.presets); the peak of the bore-wear profile and its mid-stroke mean, with 95 % intervals over
    realizations."""
    rows = []
    from wecjax.presets import preset

    for label, factor, beta in SIZE_MACHINES:
        if isinstance(factor, str):  # a named machine, as it is (no pilot)
            base = preset(factor)
            beta = base["oil.bulk_modulus"]
        else:
            base = operating(4.25, 9.5, {"motor.generator_damping": R_G * factor}, FULL, log)
        for length in SIZE_LENGTHS:
            r = length / 2.5  # A_p,ref / A_p at the reference volume
            overrides = {
                "cylinder.half_length": length,
                "end_stop.x_end": length - 0.5,
                "oil.bulk_modulus": beta,
                "motor.generator_damping": base["motor.generator_damping"] * r * r,
                "hp.initial_pressure": base["hp.initial_pressure"] * r,
                "hp.precharge_pressure": base["hp.precharge_pressure"] * r,
            }
            row = dict(machine=label, half_length=length, bulk_modulus=beta)
            for model in ("compressible", "incompressible"):
                rec = run_cell(4.25, 9.5, overrides, model, **FULL, log=log)
                for key, name in (("per_realization_peak", "peak"), ("per_realization_mid", "mid")):
                    m, _, half = mc.confidence_interval(np.asarray(rec[key])[np.isfinite(rec[key])])
                    row[f"{name}_{model}"], row[f"{name}_{model}_ci"] = float(m), float(half)
                row[f"mean_power_{model}"] = rec["mean_power"]
                row[f"blocked_fraction_{model}"] = rec["blocked_fraction"]
            rows.append(row)
    return rows


LEVEL_CHECK = (1.0, 4.0, 8.0)  # R_g factors (0.63, 1.28, 1.58 F_m,opt at Hs = 4.25 m)


def level_check(out_dir: Path | None, log) -> list[dict]:
    """The crossing prediction level by level (issue 38, item 1): at three force levels
    (Hs = 4.25 m, beta = 1.4 GPa), kappa inside blocked periods against 4 N A rho(X) from the
    periods alone, and the compressible model's crossing excess over the incompressible one, per
    bore level. Recorded runs (16 x 1500 s) of their own, keeping the per-level start rates."""
    from wecjax import blocked

    rows, panels = [], []
    for factor in LEVEL_CHECK:
        machine = operating(4.25, 9.5, {"motor.generator_damping": R_G * factor}, FULL, log)
        machine = {**machine, "oil.bulk_modulus": 1.4e9}
        c = run_cell(4.25, 9.5, machine, "compressible", **FULL, seed=100, log=log)
        i = run_cell(4.25, 9.5, machine, "incompressible", **FULL, seed=100, log=log)
        levels = np.asarray(c["levels"])
        predicted = blocked.predicted_crossing_rate(
            np.asarray(c["blocked_entry_rate"]), float(levels[1] - levels[0]), c["hfo_amplitude_mean"], c["hfo_cycles_per_blocked_period"]
        )
        measured = np.asarray(c["blocked_crossing_rate"])
        excess = np.asarray(c["crossing_rate"]) - np.asarray(i["crossing_rate"])
        band = np.abs(levels) <= 1.5
        rows.append(
            dict(
                generator_damping=R_G * factor,
                force=c["force_level"],
                predicted_over_measured=float(predicted[band].sum() / measured[band].sum()),
                correlation=float(np.corrcoef(predicted[band], measured[band])[0, 1]),
                blocked_share_of_excess=float(measured[band].sum() / excess[band].sum()),
            )
        )
        panels.append((factor, levels, measured, predicted, excess))
    if out_dir is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(len(panels), 1, figsize=(9, 3.2 * len(panels)), sharex=True)
        for ax, (factor, levels, measured, predicted, excess), row in zip(axes, panels, rows):
            ax.plot(levels, measured, label="crossings inside blocked periods (simulated)")
            ax.plot(levels, predicted, "--", label="4 N A rho(X), from the periods alone")
            ax.plot(levels, excess, lw=0.8, label="compressible minus incompressible crossings")
            ax.axhline(0, color="k", lw=0.5)
            ax.set(ylabel="crossing rate [1/s]", title=f"R_g = {R_G * factor:g} ({row['force'] / 1e3:.0f} kN), Hs = 4.25 m, 1.4 GPa")
            ax.legend(fontsize=7)
        axes[-1].set(xlabel="X [m]", xlim=(-2.0, 2.0))
        fig.tight_layout()
        out_dir.mkdir(parents=True, exist_ok=True)
        fig.savefig(out_dir / "hfo_levels.png", dpi=100)
        plt.close(fig)
    return rows


def plot_map(cells: list[dict], optimum: dict, out: Path) -> list[Path]:
    """Contour maps of the mid-stroke ratio over force level x bulk modulus, one figure per sea
    state with both protocols, the paper's point (F_m,opt, beta = 1.4 GPa, where the paper's 1.48
    should be) and wecjax's reference marked; the entrained-air cells as a strip below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    levels = np.arange(0.80, 1.6001, 0.05)
    for hs in sorted({c["hs"] for c in cells}, reverse=True):
        fig, axes = plt.subplots(1, 2, figsize=(13, 5.8), sharey=True)
        for ax, protocol in zip(axes, ("same_machine", "same_hp_pressure")):
            rows = [c for c in cells if c["hs"] == hs and c["protocol"] == protocol and c["air_fraction"] == 0]
            x = np.log10([c["force_level"] for c in rows])
            y = np.array([c["bulk_modulus"] / 1e9 for c in rows])
            z = np.array([c["ratio_mid"] for c in rows])
            cs = ax.tricontourf(x, y, z, levels=levels, cmap="RdBu_r", extend="both")
            ax.tricontour(x, y, z, levels=[1.0, 1.48], colors="k", linewidths=[1.0, 1.5], linestyles=["-", "--"])
            for c, xx, yy in zip(rows, x, y):
                ax.annotate(f"{c['ratio_mid']:.2f}", (xx, yy), fontsize=7, ha="center", va="bottom", xytext=(0, 2), textcoords="offset points")
            ref = [c for c in rows if c["generator_damping"] == R_G and c["bulk_modulus"] == 1.4e9]
            if ref:
                ax.plot(np.log10(ref[0]["force_level"]), 1.4, "g*", ms=15, mec="k", label=f"wecjax reference: {ref[0]['ratio_mid']:.2f}")
            ax.plot(0.0, 1.4, "mX", ms=12, mec="k", label=f"paper's stated machine (F_m,opt, 1.4 GPa); paper: {PAPER_RATIO:.2f}")
            for c in (c for c in cells if c["hs"] == hs and c["protocol"] == protocol and c["air_fraction"] > 0):
                yy = 0.3 if c["air_fraction"] < 0.005 else 0.15
                ax.scatter(np.log10(c["force_level"]), yy, c=[c["ratio_mid"]], cmap="RdBu_r", vmin=levels[0], vmax=levels[-1], s=70, marker="s", edgecolors="k")
                ax.annotate(
                    f"{c['ratio_mid']:.2f}", (np.log10(c["force_level"]), yy), fontsize=7, ha="center", va="bottom", xytext=(0, 5), textcoords="offset points"
                )
            ax.axhline(0.42, color="0.5", lw=0.6)
            ax.set_xlim(x.min() - 0.05, x.max() + 0.05)
            ax.set(xlabel="log10 (F_m / F_m,opt)", title=f"Hs = {hs} m, {protocol.replace('_', ' ')}")
            ax.legend(fontsize=8, loc="upper left", framealpha=0.9)
        axes[0].set_yticks([0.15, 0.3, 0.5, 0.7, 1.0, 1.4, 1.8], ["1.4 + 1 % air", "1.4 + 0.1 % air", "0.5", "0.7", "1.0", "1.4", "1.8"])
        axes[0].set_ylabel("bulk modulus [GPa]")
        fig.colorbar(cs, ax=axes, label="mid-stroke bore wear, compressible / incompressible (dashed: 1.48)")
        path = out / f"hfo_map_hs{hs:g}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


POWER_FRACTIONS = (0.9, 0.8, 0.7, 0.6, 0.5)


def worst_on_grid(cells: list[dict], optimum: dict) -> list[dict]:
    """The largest mid-stroke ratio on the map's grid (same machine) among the machines whose
    mean power is at least each fraction of the power-optimal incompressible machine's: what
    the paper's effect costs in power. A grid search, not the gradient ascent of issue 38 item 5."""
    rows = []
    for hs, opt in optimum.items():
        hs = float(hs)
        for frac in POWER_FRACTIONS:
            ok = [c for c in cells if c["hs"] == hs and c["protocol"] == "same_machine" and c["mean_power"] >= frac * opt["mean_power"]]
            if ok:
                c = max(ok, key=lambda c: c["ratio_mid"])
                rows.append(
                    dict(
                        hs=hs,
                        power_fraction=frac,
                        ratio_mid=c["ratio_mid"],
                        ratio_mid_ci=c["ratio_mid_ci"],
                        ratio_at_minus_0_02=c["ratio_at_minus_0_02"],
                        ratio_at_minus_0_02_ci=c["ratio_at_minus_0_02_ci"],
                        generator_damping=c["generator_damping"],
                        bulk_modulus=c["bulk_modulus"],
                        air_fraction=c["air_fraction"],
                        force_level=c["force_level"],
                        mean_power=c["mean_power"] / opt["mean_power"],
                    )
                )
    return rows


def markdown(out: dict) -> str:
    """The tables docs/hfo.md shows, from a study's results."""
    lines = []
    if "hypotheses" in out:
        lines += [
            "| factor | ratio over \\|X\\| <= 0.3 m | ratio at X = -0.02 m | blocked | HFO amplitude | cycles / period | dead band |",
            "|---|---|---|---|---|---|---|",
        ]
        for h in out["hypotheses"]:
            c = h["compressible"]
            lines.append(
                f"| {h['name']} | {h['ratio_mid']:.3f} +- {h['ratio_mid_ci']:.3f} | {h['ratio_at_minus_0_02']:.3f} +- "
                f"{h['ratio_at_minus_0_02_ci']:.3f} | {h['blocked_fraction']:.2f} | {1e3 * h['hfo_amplitude_median']:.1f} mm | "
                f"{c['hfo_cycles_per_blocked_period']:.2f} | {1e3 * c['dead_band_mean']:.0f} mm |"
            )
        lines.append("")
    if "map" in out:
        for hs in sorted({c["hs"] for c in out["map"]}, reverse=True):
            for protocol in ("same_machine", "same_hp_pressure"):
                rows = [c for c in out["map"] if c["hs"] == hs and c["protocol"] == protocol]
                oils = sorted({(c["air_fraction"], c["bulk_modulus"]) for c in rows}, key=lambda o: (o[0] > 0, o[1], o[0]))
                head = [f"air {100 * a:g} %" if a > 0 else f"beta {b / 1e9:.1f} GPa" for a, b in oils]
                lines += [
                    f"Hs = {hs} m, {protocol.replace('_', ' ')}: mid-stroke ratio (95 % half-width)",
                    "",
                    "| R_g | F_m / F_m,opt | blocked | " + " | ".join(head) + " |",
                    "|---" * (3 + len(head)) + "|",
                ]
                for rg in sorted({c["generator_damping"] for c in rows}):
                    cells = {(c["air_fraction"], c["bulk_modulus"]): c for c in rows if c["generator_damping"] == rg}
                    ref = cells.get((0.0, 1.4e9), next(iter(cells.values())))
                    vals = [f"{cells[o]['ratio_mid']:.2f} +- {cells[o]['ratio_mid_ci']:.2f}" if o in cells else "" for o in oils]
                    lines.append(f"| {rg:g} | {ref['force_level']:.2f} | {ref['blocked_fraction']:.2f} | " + " | ".join(vals) + " |")
                lines.append("")
        lines += [
            "Mechanism, Hs = 4.25 m, beta = 1.4 GPa, same machine (means over \\|X\\| <= 0.3 m):",
            "",
            "| F_m / F_m,opt | chi = 2 A_entry / D | cycles / period | kappa in blocked periods [1/s], measured | predicted | "
            "kappa, incompressible [1/s] | kappa excess [1/s] | sealed pressure ratio | wear ratio |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for c in sorted(
            (
                c
                for c in out["map"]
                if c["hs"] == 4.25 and c["protocol"] == "same_machine" and c["bulk_modulus"] == 1.4e9 and c["air_fraction"] == 0 and "clipping" in c
            ),
            key=lambda c: c["force_level"],
        ):
            excess = c["crossing_rate_mid"] - c["crossing_rate_mid_incompressible"]
            lines.append(
                f"| {c['force_level']:.2f} | {c['clipping']:.2f} | {c['hfo_cycles_per_blocked_period']:.2f} | "
                f"{c['blocked_crossing_rate_mid']:.4f} | {c['predicted_blocked_crossing_rate_mid']:.4f} | "
                f"{c['crossing_rate_mid_incompressible']:.4f} | {excess:+.4f} | "
                f"{c['sealed_pressure_ratio_mid']:.3f} | {c['ratio_mid']:.3f} |"
            )
        lines.append("")
    if "worst_on_grid" in out:
        lines += [
            "| Hs [m] | power at least | largest ratio over \\|X\\| <= 0.3 m | at X = -0.02 m | R_g | oil | F_m / F_m,opt | its power |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in out["worst_on_grid"]:
            oil = f"{r['bulk_modulus'] / 1e9:.1f} GPa" + (f" + {100 * r['air_fraction']:g} % air" if r["air_fraction"] else "")
            lines.append(
                f"| {r['hs']:g} | {r['power_fraction']:.0%} of P_opt | {r['ratio_mid']:.2f} +- {r['ratio_mid_ci']:.2f} | "
                f"{r['ratio_at_minus_0_02']:.2f} +- {r['ratio_at_minus_0_02_ci']:.2f} | {r['generator_damping']:g} | {oil} | "
                f"{r['force_level']:.2f} | {r['mean_power']:.2f} P_opt |"
            )
        lines.append("")
    if "size" in out:
        lines += [
            "| machine | L [m] | peak bore wear, compressible [1e-14 m/s] | incompressible | mid-stroke, compressible | incompressible |",
            "|---|---|---|---|---|---|",
        ]
        for r in out["size"]:
            lines.append(
                f"| {r['machine']} | {r['half_length']:g} | {1e14 * r['peak_compressible']:.3f} +- {1e14 * r['peak_compressible_ci']:.3f} | "
                f"{1e14 * r['peak_incompressible']:.3f} +- {1e14 * r['peak_incompressible_ci']:.3f} | "
                f"{1e14 * r['mid_compressible']:.3f} +- {1e14 * r['mid_compressible_ci']:.3f} | "
                f"{1e14 * r['mid_incompressible']:.3f} +- {1e14 * r['mid_incompressible_ci']:.3f} |"
            )
    return "\n".join(lines)


def fitted_results() -> tuple[dict | None, dict | None]:
    """The paper's machine and the worst plausible case, as experiments/paper_fit.py recorded
    them (None where it has not been run): the fitted parameters, each target beside the
    paper's value (the wear from hard counts on fresh realizations), and the worst case's ratio."""
    base = RECORDS.parent / "paper_fit"
    fit = worst = None
    if (base / "fit.json").exists():
        r = json.loads((base / "fit.json").read_text())
        chk = r["check"]
        from paper_fit import TARGETS, k_min

        ours = {
            "bore_wear_at_minus_0_02": chk["bore_wear_at_minus_0_02"],
            "bore_wear_at_minus_0_02_incompressible": chk["bore_wear_at_minus_0_02_incompressible"],
            "table1_k_min": k_min(r["parameters"]["oil.bulk_modulus"]),
        }
        fit = dict(
            parameters={
                **r["parameters"],
                "hp.precharge_pressure": r["accumulator"]["precharge_pressure"],
                "hp.initial_pressure": r["accumulator"]["initial_pressure"],
            },
            targets=[dict(name=k, paper=TARGETS[k][0], wecjax=ours[k], unit=TARGETS[k][1], source=TARGETS[k][2]) for k in TARGETS],
            check=chk,
            preset="paper",
        )
        if (base / "figures.json").exists():  # the preset against the paper's other figures (ranges read off them)
            fig = json.loads((base / "figures.json").read_text())
            heavy, light = fig["hs_4.25"], fig["hs_1.5"]
            fit["targets"] += [
                dict(name="max_abs_x", paper=[0.0, 2.5], wecjax=heavy["max_abs_x_median"], unit="m", source="Fig. 7"),
                dict(name="crossing_rate_over_abs_x_le_1_5", paper=[0.05, 0.2], wecjax=heavy["crossing_rate_range"], unit="1/s", source="Fig. 14"),
                dict(name="mean_sealed_pressure_hs_1_5", paper=[5e6, 10e6], wecjax=light["mean_sealed_pressure"], unit="Pa", source="Fig. 17, L = 2.5 m"),
                dict(
                    name="velocity_zero_crossing_rate_hs_1_5",
                    paper=[0.5, 2.0],
                    wecjax=light["velocity_zero_crossing_rate"],
                    unit="1/s",
                    source="Fig. 17, L = 2.5 m",
                ),
            ]
    if (base / "worst.json").exists():
        r = json.loads((base / "worst.json").read_text())
        chk = r["check"]
        worst = dict(
            parameters=r["parameters"],
            ratio_mid=chk["ratio_mid"],
            ratio_mid_ci=chk["ratio_mid_ci"],
            ratio_at_minus_0_02=chk["ratio_at_minus_0_02"],
            ratio_at_minus_0_02_ci=chk["ratio_at_minus_0_02_ci"],
            mean_power=chk["mean_power"],
            power_floor=r["power_fraction"] * r["power_optimum"],
        )
    return fit, worst


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--quick", action="store_true", help="4 hypotheses at 4 x 700 s; the rest from the records")
    p.add_argument("--part", choices=("hypotheses", "map", "size", "levels", "all"), default="all")
    p.add_argument("--plot", metavar="DIR", help="write the contour maps there")
    p.add_argument("--markdown", action="store_true", help="print the tables of docs/hfo.md")
    args = p.parse_args(argv)
    log = (lambda m: print(m, file=sys.stderr)) if args.json else print
    out = {"paper_ratio_at_minus_0_02": PAPER_RATIO}
    if args.part in ("hypotheses", "all"):
        out["hypotheses"] = hypotheses(args.quick, log)
    if args.part in ("map", "all"):  # --quick: the recorded full map (nothing is recomputed where every cell is on record)
        out["map"], out["force_optimum"] = force_map(False, log)
        out["worst_on_grid"] = worst_on_grid(out["map"], out["force_optimum"])
        if args.plot:
            for path in plot_map(out["map"], out["force_optimum"], Path(args.plot)):
                log(f"wrote {path}")
    if args.part in ("size", "all"):
        out["size"] = size_sweep(log)
    if args.part in ("levels", "all"):
        out["levels"] = level_check(Path(args.plot) if args.plot else None, log)
    out["paper_fit"], out["worst_case"] = fitted_results()
    if args.json:
        print(json.dumps(out, indent=1, default=float))
    elif args.markdown:
        print(markdown(out))
    else:
        for h in out.get("hypotheses", []):
            print(
                f"{h['name']:<34s} ratio mid {h['ratio_mid']:.3f} +- {h['ratio_mid_ci']:.3f}, at -0.02 m "
                f"{h['ratio_at_minus_0_02']:.3f} +- {h['ratio_at_minus_0_02_ci']:.3f}; blocked {h['blocked_fraction']:.2f}, "
                f"HFO {1e3 * h['hfo_amplitude_median']:.1f} mm"
            )
    return out


if __name__ == "__main__":
    main()
