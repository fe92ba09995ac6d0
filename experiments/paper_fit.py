"""The machine the paper most likely simulated, by gradient descent, and the worst plausible case
(issue 38, items 4 and 5).

**Fit** (``--part fit``). The paper gives no PTO force level and prints two bulk moduli (1.4e9 Pa
in the text, 1.0e9 Pa behind Table 1). The free parameters are the generator damping R_g (which
sets the force level; motor displacement and R_g enter the motor's torque balance only as
D_m^2 / R_g, so fitting both would be degenerate) and the bulk modulus beta, inside

* R_g in [5, 640] N m s/rad (0.2 to about 2.5 times the power-optimal force at Hs = 4.25 m);
* beta in [0.5e9, 1.8e9] Pa: 1.8e9 is a stiff mineral oil at high pressure, 1.4-1.6e9 the usual
  catalogue value for ISO VG 32-46 oils, and effective values down to about 0.5e9 are measured
  with entrained air (Merritt 1967, "Hydraulic Control Systems", ch. 2; WEC-Sim's RM3 hydraulic
  example uses 1.86e9).

The targets are Fig. 15's bore wear rates at X = -0.02 m (1.58e-14 m/s compressible, 1.07e-14
m/s incompressible) and Table 1's K_min at L = 2.5 m (1.4002e7 N/m, a closed form linear in
beta). The objective is the sum of squared log residuals, with the wear from soft crossing
counts (``StreamSettings.soft_width``) over a fixed ensemble (common random numbers), minimised
by Adam (optax) in bounded log coordinates. The compressible model's gradient is its exact
reverse-mode derivative (the fused solver's discrete adjoint); the incompressible model's is a
central finite difference in log R_g on the same keys, because its autodiff derivative is
biased by the stick/release jumps (``wecjax.model.Incompressible``; docs/theory.md, the incompressible model). The
HP accumulator is pre-charged at a third of the starting machine's operating pressure and
started, at every iteration, at the previous iterate's mean HP pressure (an initial state, not a
parameter, so it carries no gradient). The fitted machine is then checked with hard counts on
fresh realizations (another seed), 16 x 1500 s, paired.

**Worst case** (``--part worst``). The same machinery maximises the soft mid-stroke ratio (bore
wear over |X| <= 0.3 m, compressible over incompressible) over the same bounds, with the
compressible machine's mean power held at or above a fraction of the power-optimal machine's
(a squared hinge penalty), and checks the result with hard counts on fresh realizations.

    python experiments/paper_fit.py [--part fit|worst|all] [--iterations N] [--json]

Results go to experiments/records/paper_fit/{fit,worst}.json; ``hfo_study.py --json`` reports them.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from wecjax.fused import request_loop_kernels

request_loop_kernels()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", 2)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import equinox as eqx  # noqa: E402
import optax  # noqa: E402

import wecjax  # noqa: E402
from wecjax import montecarlo as mc, wear  # noqa: E402
from wecjax.fused import presets  # noqa: E402
from wecjax.config import reference_config  # noqa: E402
from wecjax.pto import stiffness_table  # noqa: E402

import hfo_study  # noqa: E402

RECORDS = Path(__file__).resolve().parent / "records" / "paper_fit"
SEA = (4.25, 9.5)
# name: (lower, upper, unit); the fit's two, then the worst case's design parameters (wecjax.design.DESIGN_BOUNDS')
FIT_BOUNDS = {"motor.generator_damping": (5.0, 640.0, "N m s/rad"), "oil.bulk_modulus": (0.5e9, 1.8e9, "Pa")}
WORST_BOUNDS = {**FIT_BOUNDS, "valve.diameter": (0.02, 0.1, "m"), "hp.gas_volume": (0.5, 10.0, "m^3"), "cylinder.area_ratio": (0.5, 0.95, "-")}
RIGID_IGNORES = ("oil.bulk_modulus",)  # the incompressible model does not read it
TARGETS = {
    "bore_wear_at_minus_0_02": (1.58e-14, "m/s", "Fig. 15, compressible"),
    "bore_wear_at_minus_0_02_incompressible": (1.07e-14, "m/s", "Fig. 15, incompressible"),
    "table1_k_min": (1.4002e7, "N/m", "Table 1, L = 2.5 m"),
}
FIT_START = {"motor.generator_damping": 160.0, "oil.bulk_modulus": 1.0e9}
SIZE = dict(n=16, duration=1500.0, t_start=500.0)  # the fit's ensemble and the check's (another seed)
LEVELS = np.round(np.arange(-15, 16) * 0.02, 10)  # |X| <= 0.3 m every 0.02 m, X = -0.02 among them
AT = int(np.flatnonzero(np.isclose(LEVELS, -0.02))[0])
SOFT_WIDTH = 0.02  # [m]
FD_STEP = 0.05  # of the incompressible model's central difference, in log p
POWER_OPTIMUM = 188e3  # [W], the power-optimal machine at Hs = 4.25 m (hfo_study's force map: R_g = 40)
POWER_FRACTION = 0.7
# The worst case starts feasible, from the map's worst cell at 70 % of the optimum power (R_g = 80,
# 0.5 GPa; beta from 0.7 GPa, inside the bounds), the rest at the reference's values.
WORST_START = {"motor.generator_damping": 80.0, "oil.bulk_modulus": 0.7e9, "valve.diameter": 0.05, "hp.gas_volume": 3.0, "cylinder.area_ratio": 0.75}


class Problem:
    """Parameters as bounded log coordinates u (p = exp(log lo + (log hi - log lo) sigmoid(u))),
    and the soft wear of both models on one fixed ensemble (common random numbers): the
    compressible model with its reverse-mode gradient, the incompressible one with central
    differences in log p."""

    def __init__(self, bounds: dict, size: dict, seed: int = 0):
        self.bounds, self.names = bounds, list(bounds)
        self.keys = jax.random.split(jax.random.PRNGKey(seed), size["n"])
        self.settings = mc.StreamSettings(duration=size["duration"], t_start=size["t_start"], soft_width=SOFT_WIDTH)
        self.sea = wecjax.SeaState(hs=SEA[0], tp=SEA[1])
        self.reverse = presets.OPTIMISE_REVERSE
        self.rigid = presets.for_model("incompressible", 1e-6)
        self._grad = jax.jit(jax.value_and_grad(self._compressible, has_aux=True), static_argnums=3)
        self._rigid = jax.jit(self._incompressible)

    def values(self, u) -> dict:
        out = {}
        for i, (name, (lo, hi, _)) in enumerate(self.bounds.items()):
            out[name] = jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * jax.nn.sigmoid(u[i]))
        return out

    def coordinates(self, values: dict) -> jnp.ndarray:
        u = []
        for name, (lo, hi, _) in self.bounds.items():
            s = (math.log(values[name]) - math.log(lo)) / (math.log(hi) - math.log(lo))
            u.append(math.log(s / (1.0 - s)))
        return jnp.asarray(u, jnp.float64)

    def dlogp_du(self, u) -> np.ndarray:
        s = np.asarray(jax.nn.sigmoid(u))
        return np.array([math.log(hi) - math.log(lo) for lo, hi, _ in self.bounds.values()]) * s * (1.0 - s)

    @staticmethod
    def machine(values: dict, state: dict):
        """The reference machine with ``values`` (may be tracers) and the HP accumulator's
        ``state`` (precharge, initial pressure [Pa]; constants)."""
        p = reference_config(overrides={"hp.precharge_pressure": state["precharge"], "hp.initial_pressure": state["initial"]})
        for name, value in values.items():
            group, field = name.split(".")
            p = eqx.tree_at(lambda q, g=group, f=field: getattr(getattr(q, g), f), p, value)
        return p

    def _stats(self, params, model, solver):
        sums = mc.sharded_ensemble_statistics(params, self.sea, self.keys, jnp.asarray(LEVELS), model=model, settings=self.settings, solver=solver)
        bore = jnp.mean(wear.bore_wear_rate(sums.soft_pressure_at_crossings, sums.time[:, None], wear.WearParameters()), axis=0)
        return dict(bore=bore, power=jnp.mean(sums.energy / sums.time), hp=jnp.mean(sums.hp_pressure / sums.time), failed=jnp.sum(sums.result != 0))

    def _compressible(self, u, state, floor, what):
        out = self._stats(self.machine(self.values(u), state), wecjax.Compressible(), self.reverse)
        shortfall = jnp.maximum(floor - jnp.log(out["power"]), 0.0)
        logs = dict(at=jnp.log(out["bore"][AT]), worst=jnp.log(jnp.mean(out["bore"])) - 50.0 * shortfall**2)
        return logs[what], out

    def _incompressible(self, values, state):
        return self._stats(self.machine(values, state), wecjax.Incompressible(), self.rigid)

    def compressible(self, u, state, what: str, floor: float = 0.0):
        """(value, stats, its gradient in u); ``what``: "at" (the log wear at X = -0.02 m) or
        "worst" (the log mean wear over |X| <= 0.3 m less 50 x the squared shortfall of the log
        mean power below ``floor``)."""
        (v, out), g = self._grad(u, state, floor, what)
        return float(v), jax.device_get(out), np.asarray(g)

    def incompressible(self, u, state) -> tuple[dict, dict]:
        """Stats at u, and {name: (stats at log p - h, stats at log p + h)} for every parameter the model reads."""
        values = {k: float(v) for k, v in self.values(u).items()}
        run = lambda vals: jax.device_get(self._rigid({k: jnp.asarray(v) for k, v in vals.items()}, state))  # noqa: E731
        centre, sides = run(values), {}
        for name in self.names:
            if name not in RIGID_IGNORES:
                sides[name] = tuple(run({**values, name: values[name] * math.exp(s * FD_STEP)}) for s in (-1, 1))
        return centre, sides

    def rigid_gradient(self, u, sides: dict, key) -> np.ndarray:
        """d log key(stats) / du from the central differences (0 where the model ignores p)."""
        g = np.zeros(len(self.names))
        for i, name in enumerate(self.names):
            if name in sides:
                lo, hi = (key(s) for s in sides[name])
                g[i] = (math.log(hi) - math.log(lo)) / (2 * FD_STEP)
        return g * self.dlogp_du(u)


def k_min(beta: float) -> float:
    """Table 1's K_min [N/m] at L = 2.5 m for bulk modulus ``beta`` (eqs. 23-25)."""
    p = reference_config()
    return stiffness_table(
        (2.5,), float(p.cylinder.volume), float(p.cylinder.area_ratio), beta, float(p.body.mass + p.body.added_mass_inf), float(p.body.hydrostatic_stiffness)
    )[0]["K_min"]


def accumulator(r_g: float, log) -> dict:
    """Pre-charge and initial HP pressure of a machine with generator damping ``r_g``: from the
    incompressible pilot run at the reference's 1.4e9 (hfo_study.operating; recorded)."""
    op = hfo_study.operating(*SEA, {"motor.generator_damping": r_g}, None, log)
    return {"precharge": op["hp.precharge_pressure"], "initial": op["hp.initial_pressure"]}


def fit(iterations: int, learning_rate: float, log, size: dict = SIZE) -> dict:
    """Adam on the squared log residuals of TARGETS in (R_g, beta)."""
    prob = Problem(FIT_BOUNDS, size, seed=0)
    state = accumulator(FIT_START["motor.generator_damping"], log)
    precharge_from = FIT_START["motor.generator_damping"]
    u = prob.coordinates(FIT_START)
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, max(iterations, 1), alpha=0.1))
    opt_state = opt.init(u)
    history = []
    for it in range(iterations + 1):
        t0 = time.perf_counter()
        lw_c, c, g_c = prob.compressible(u, state, "at")
        rigid, sides = prob.incompressible(u, state)
        lw_i = math.log(rigid["bore"][AT])
        g_i = prob.rigid_gradient(u, sides, lambda s: s["bore"][AT])
        beta = float(prob.values(u)["oil.bulk_modulus"])
        r = np.array(
            [
                lw_c - math.log(TARGETS["bore_wear_at_minus_0_02"][0]),
                lw_i - math.log(TARGETS["bore_wear_at_minus_0_02_incompressible"][0]),
                math.log(k_min(beta) / TARGETS["table1_k_min"][0]),
            ]
        )
        g_k = np.zeros(2)
        g_k[1] = prob.dlogp_du(u)[1]  # K_min is linear in beta
        jac = np.stack([g_c, g_i, g_k])
        grad = 2.0 * jac.T @ r
        rec = dict(
            iteration=it,
            objective=float(r @ r),
            residuals=r.tolist(),
            values={k: float(v) for k, v in prob.values(u).items()},
            bore_wear_at_minus_0_02=math.exp(lw_c),
            bore_wear_at_minus_0_02_incompressible=math.exp(lw_i),
            mean_power=float(c["power"]),
            mean_hp_pressure=float(c["hp"]),
            failed=int(c["failed"]) + int(rigid["failed"]),
            seconds=time.perf_counter() - t0,
        )
        history.append(rec)
        log(
            f"fit {it:2d}: J {rec['objective']:.4f} residuals {np.round(r, 4).tolist()} R_g {rec['values']['motor.generator_damping']:.1f} "
            f"beta {beta:.3g} wear {rec['bore_wear_at_minus_0_02']:.3g}/{rec['bore_wear_at_minus_0_02_incompressible']:.3g} "
            f"P {rec['mean_power'] / 1e3:.0f} kW HP {rec['mean_hp_pressure'] / 1e6:.1f} MPa ({rec['seconds']:.0f} s)"
        )
        if it == iterations:
            break
        updates, opt_state = opt.update(jnp.asarray(grad), opt_state, u)
        u = optax.apply_updates(u, updates)
        state = {**state, "initial": float(c["hp"])}  # start the next iterate at this one's operating pressure
    best = min(history, key=lambda h: h["objective"] if h["failed"] == 0 else math.inf)
    return dict(
        parameters=best["values"],
        accumulator=dict(precharge_pressure=state["precharge"], precharge_from_generator_damping=precharge_from, initial_pressure=best["mean_hp_pressure"]),
        history=history,
        best_iteration=best["iteration"],
    )


def worst(iterations: int, learning_rate: float, log, size: dict = SIZE, fraction: float = POWER_FRACTION) -> dict:
    """Adam ascent of the soft log mid-stroke ratio over WORST_BOUNDS with the compressible
    machine's mean power >= ``fraction`` x POWER_OPTIMUM (squared hinge in log power, weight 50)."""
    prob = Problem(WORST_BOUNDS, size, seed=0)
    start = dict(WORST_START)
    state = accumulator(start["motor.generator_damping"], log)
    u = prob.coordinates(start)
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, max(iterations, 1), alpha=0.1))
    opt_state = opt.init(u)
    history = []
    floor = math.log(fraction * POWER_OPTIMUM)
    for it in range(iterations + 1):
        t0 = time.perf_counter()
        j_c, c, g_c = prob.compressible(u, state, "worst", floor)
        rigid, sides = prob.incompressible(u, state)
        lw_i = math.log(float(np.mean(rigid["bore"])))
        g_i = prob.rigid_gradient(u, sides, lambda s: float(np.mean(s["bore"])))
        lp = math.log(float(c["power"]))
        objective, grad = j_c - lw_i, g_c - g_i  # maximised
        rec = dict(
            iteration=it,
            objective=objective,
            ratio_mid_soft=float(np.mean(c["bore"]) / np.mean(rigid["bore"])),
            mean_power=math.exp(lp),
            values={k: float(v) for k, v in prob.values(u).items()},
            mean_hp_pressure=float(c["hp"]),
            feasible=bool(lp >= floor),
            failed=int(c["failed"]) + int(rigid["failed"]),
            seconds=time.perf_counter() - t0,
        )
        history.append(rec)
        log(
            f"worst {it:2d}: ratio {rec['ratio_mid_soft']:.3f} P {rec['mean_power'] / 1e3:.0f} kW "
            + " ".join(f"{k.split('.')[-1]} {v:.3g}" for k, v in rec["values"].items())
            + f" ({rec['seconds']:.0f} s)"
        )
        if it == iterations:
            break
        updates, opt_state = opt.update(jnp.asarray(-grad), opt_state, u)
        u = optax.apply_updates(u, updates)
        state = {**state, "initial": float(c["hp"])}
    ok = [h for h in history if h["feasible"] and h["failed"] == 0]
    best = max(ok or history, key=lambda h: h["objective"])
    return dict(
        parameters=best["values"],
        accumulator=dict(precharge_pressure=state["precharge"], initial_pressure=best["mean_hp_pressure"]),
        power_fraction=fraction,
        power_optimum=POWER_OPTIMUM,
        history=history,
        best_iteration=best["iteration"],
    )


def check(result: dict, log) -> dict:
    """Hard counts on fresh realizations (seed 1), both models, paired (hfo_study.run_cell)."""
    overrides = {
        **result["parameters"],
        "hp.precharge_pressure": result["accumulator"]["precharge_pressure"],
        "hp.initial_pressure": result["accumulator"]["initial_pressure"],
    }
    c = hfo_study.run_cell(*SEA, overrides, "compressible", **SIZE, seed=1, log=log)
    i = hfo_study.run_cell(*SEA, overrides, "incompressible", **SIZE, seed=1, log=log)
    mid, mid_ci = hfo_study.paired(c, i, "per_realization_mid")
    at, at_ci = hfo_study.paired(c, i, "per_realization_at")
    levels = np.asarray(c["levels"])
    k = int(np.flatnonzero(np.isclose(levels, -0.02))[0])
    return dict(
        ratio_mid=mid,
        ratio_mid_ci=mid_ci,
        ratio_at_minus_0_02=at,
        ratio_at_minus_0_02_ci=at_ci,
        bore_wear_at_minus_0_02=c["bore_wear_rate"][k],
        bore_wear_at_minus_0_02_incompressible=i["bore_wear_rate"][k],
        mean_power=c["mean_power"],
        mean_power_ci=c["mean_power_ci"],
        mean_hp_pressure=c["mean_hp_pressure"],
        blocked_fraction=c["blocked_fraction"],
        hfo_amplitude_median=c["hfo_amplitude_median"],
        velocity_zero_crossing_rate=c["velocity_zero_crossing_rate"],
        crossing_rate_mid=c["crossing_rate_mid"],
        max_crossing_rate=float(np.max(c["crossing_rate"])),
        n_failed=c["n_failed"] + i["n_failed"],
    )


def gradient_check(log, size: dict = dict(n=8, duration=1000.0, t_start=300.0), steps=(0.05, 0.2)) -> dict:
    """The compressible model's reverse-mode elasticities at the fitted machine, d log J / d log p
    for J = the soft wear at X = -0.02 m ("at") and its mean over |X| <= 0.3 m ("mid"), against
    central differences of the same soft objectives on the same keys at two steps in log p."""
    fitted = json.loads((RECORDS / "fit.json").read_text())
    prob = Problem(FIT_BOUNDS, size, seed=0)
    state = {"precharge": fitted["accumulator"]["precharge_pressure"], "initial": fitted["accumulator"]["initial_pressure"]}
    values = fitted["parameters"]
    out = {}
    for what, label in (("at", "at"), ("worst", "mid")):
        u = prob.coordinates(values)
        _, _, g = prob.compressible(u, state, what)
        reverse = g / prob.dlogp_du(u)
        for i, name in enumerate(prob.names):
            row = dict(reverse=float(reverse[i]))
            for step in steps:
                sides = [prob.compressible(prob.coordinates({**values, name: values[name] * math.exp(s * step)}), state, what)[0] for s in (-1, 1)]
                row[f"central_difference_{step:g}"] = (sides[1] - sides[0]) / (2 * step)
            out[f"{label}/{name}"] = row
            log(f"d log {label} / d log {name}: " + ", ".join(f"{k} {v:.4f}" for k, v in row.items()))
    return dict(size=size, elasticities=out)


def figures(log, name: str = "paper") -> dict:
    """The preset machine against the paper's other published figures, compressible model,
    hard counts, 16 x 1500 s (seed 1): Fig. 7 (|X| within about 2.5 m), Fig. 14 (crossing
    rates 0.05-0.2 1/s over |X| <= 1.5 m) at Hs = 4.25 m, and Fig. 17's L = 2.5 m point at
    Hs = 1.5 m (velocity zero crossings 0.5-2 1/s, mean sealed pressure 5-10 MPa), started
    at the operating HP pressure of an incompressible pilot run in that sea state."""
    from wecjax.presets import preset

    machine = preset(name)
    out = {}
    for hs in (4.25, 1.5):
        overrides = dict(machine)
        if hs != SEA[0]:
            pilot = hfo_study.run_cell(hs, SEA[1], machine, "incompressible", **hfo_study.PILOT, log=log)
            overrides["hp.initial_pressure"] = pilot["mean_hp_pressure"]
        params = reference_config(overrides=overrides)
        levels = mc.default_levels(params, 0.05)
        settings = mc.StreamSettings(duration=SIZE["duration"], t_start=SIZE["t_start"])
        keys = jax.random.split(jax.random.PRNGKey(1), SIZE["n"])
        sums = mc.sharded_ensemble_statistics(
            params, wecjax.SeaState(hs=hs, tp=SEA[1]), keys, levels, settings=settings, solver=presets.for_model("compressible", 1e-6)
        )
        r = mc.monte_carlo(jax.device_get(sums), levels)
        band = np.abs(levels) <= 1.5 + 1e-9
        out[f"hs_{hs:g}"] = dict(
            hs=hs,
            max_abs_x_median=float(np.median(r["per_realization"]["max_abs_x"])),
            crossing_rate_range=[float(np.min(r["crossing_rate"][band])), float(np.max(r["crossing_rate"][band]))],
            velocity_zero_crossing_rate=float(r["velocity_zero_crossing_rate"]),
            mean_sealed_pressure=float(r["mean_cylinder_pressure"]),
            mean_hp_pressure=float(r["mean_hp_pressure"]),
            mean_power=float(r["mean_power"]),
            blocked_fraction=float(r["blocked_fraction"]),
            hfo_amplitude_median=float(r["hfo_amplitude_median"]),
            n_failed=int(r["n_failed"]),
        )
        log(f"{name} at Hs = {hs}: {out[f'hs_{hs:g}']}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("fit", "worst", "gradient-check", "figures", "all"), default="all")
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--size", help="N,DURATION,T_START of the ensemble (a trial: nothing is recorded or checked)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    trial = args.size is not None
    size = SIZE if not trial else dict(zip(("n", "duration", "t_start"), (int(args.size.split(",")[0]), *map(float, args.size.split(",")[1:]))))
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    RECORDS.mkdir(parents=True, exist_ok=True)
    out = {}
    if args.part == "gradient-check":
        (RECORDS / "gradient_check.json").write_text(json.dumps(gradient_check(log), indent=1))
        return
    if args.part == "figures":
        (RECORDS / "figures.json").write_text(json.dumps(figures(log), indent=1))
        return
    for part, run in (("fit", fit), ("worst", worst)):
        if args.part in (part, "all"):
            result = run(args.iterations, args.lr, log, size)
            if trial:
                continue
            result["check"] = check(result, log)
            (RECORDS / f"{part}.json").write_text(json.dumps(result, indent=1))
            out[part] = result
    if args.json:
        print(json.dumps({k: {kk: v[kk] for kk in ("parameters", "accumulator", "check")} for k, v in out.items()}, indent=1))


if __name__ == "__main__":
    main()
