"""Throughput: wecjax (diffrax Kvaerno3 (the default), jit + vmap) against scipy solve_ivp on the same equations.

Both integrate the compressible model (SPEC section 1) from wecjax's initial state under the same
irregular-sea excitation histories, on the same scaled states (y / Compressible().state_scale)
with the same rtol/atol. scipy gets an independent numpy port of the right-hand side
(benchmarks/_numpy_model.py, checked here against wecjax's rhs at random states) and
finite-differences its Jacobian; wecjax's Newton iteration uses a JAX Jacobian.

Measured:
  * wecjax ensemble: jit(vmap(simulate)) over --realizations excitations; compile time
    (first call minus the best run) and the best of --repeats further calls, block_until_ready.
  * wecjax single realization, un-vmapped, the same way.
  * scipy Radau, BDF, LSODA on --scipy-realizations of the same realizations, one process,
    wall time per realization (the right-hand side is pure Python/numpy, so one core).
  * agreement: max |X_wecjax - X_scipy| over the saved times, per method.
Reported as realization-seconds simulated per wall-second and as ratios.

    python benchmarks/throughput.py                      # defaults: 16 x 200 s, Hs 1.5, Tp 9.5
    python benchmarks/throughput.py --json > out.json    # one JSON object on stdout
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _numpy_model  # noqa: E402

import wecjax  # noqa: E402

SCIPY_METHODS = ("Radau", "BDF", "LSODA")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hs", type=float, default=1.5, help="significant wave height [m]")
    p.add_argument("--tp", type=float, default=9.5, help="peak period [s]")
    p.add_argument("--duration", type=float, default=200.0, help="simulated time per realization [s]")
    p.add_argument("--realizations", type=int, default=16, help="wecjax ensemble size")
    p.add_argument("--scipy-realizations", type=int, default=2, help="how many of them scipy solves")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rtol", type=float, default=1e-6)
    p.add_argument("--atol", type=float, default=1e-6)
    p.add_argument("--save-dt", type=float, default=0.1, help="save interval [s] (both solvers)")
    p.add_argument("--repeats", type=int, default=2, help="timed wecjax calls after the first (best taken)")
    p.add_argument("--methods", default=",".join(SCIPY_METHODS), help="scipy methods, comma-separated")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout, the rest on stderr")
    args = p.parse_args(argv)
    if args.realizations < 1 or args.repeats < 1:
        p.error("--realizations and --repeats must be >= 1")
    if not 0 <= args.scipy_realizations <= args.realizations:
        p.error("--scipy-realizations must be between 0 and --realizations")
    return args


def main(argv=None):
    args = parse_args(argv)
    out = sys.stderr if args.json else sys.stdout

    def log(*a):
        print(*a, file=out, flush=True)

    dev = jax.devices()[0]
    info = {
        "platform": dev.platform,
        "device_kind": getattr(dev, "device_kind", ""),
        "n_devices": jax.device_count(),
        "cpu_model": cpu_model(),
        "nproc": os.cpu_count(),
        "versions": {
            "python": platform.python_version(),
            "jax": jax.__version__,
            "diffrax": diffrax.__version__,
            "equinox": eqx.__version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
        },
    }
    log(f"device: {dev.platform} ({info['device_kind']}), {info['n_devices']} device(s); "
        f"CPU {info['cpu_model']}, nproc {info['nproc']}")
    info["load_average_at_start"] = os.getloadavg()[0]
    log(f"1-min load average at start {info['load_average_at_start']:.2f} (other processes skew the timings)")
    log(f"jax {jax.__version__}, diffrax {diffrax.__version__}, equinox {eqx.__version__}, scipy {scipy.__version__}")

    params = wecjax.reference_config()
    sea = wecjax.SeaState(hs=args.hs, tp=args.tp)
    T, n, save_dt = float(args.duration), args.realizations, args.save_dt
    rtol, atol = args.rtol, args.atol
    log(f"sea Hs={args.hs} m Tp={args.tp} s; {n} realizations x {T:g} s; rtol={rtol:g} atol={atol:g} (scaled states); "
        f"save every {save_dt:g} s")

    # --- excitation histories (built once; not part of the solve timings) ---------------------
    keys = jax.random.split(jax.random.PRNGKey(args.seed), n)
    t0 = time.perf_counter()
    excs = jax.vmap(wecjax.sea_excitation, in_axes=(0, None, None, None))(keys, sea, params.body, T)
    jax.block_until_ready(excs)
    exc_s = time.perf_counter() - t0
    log(f"excitation histories: {exc_s:.2f} s (incl. compile)")

    def one(e):
        return wecjax.simulate(params, e, t1=T, save_dt=save_dt, rtol=rtol, atol=atol)

    def compiled(fn):
        """eqx.filter_jit(fn), or fn itself if simulate() cannot be traced under an outer jit.

        wecjax.simulate builds its save times with a Python ``if`` on a jnp value, which fails
        under jit; its solve is still compiled by its own inner eqx.filter_jit, so fn alone runs
        compiled code after a little eager Python (argument checks, save times, y0).
        """
        jitted = eqx.filter_jit(fn)

        def call(x):
            if state["outer_jit"]:
                try:
                    return jitted(x)
                except (jax.errors.TracerBoolConversionError, jax.errors.ConcretizationTypeError) as err:
                    state["outer_jit"] = False
                    log(f"  note: simulate() cannot run under an outer jit ({type(err).__name__}); "
                        "timing vmap(simulate) without it (its solve is jitted inside simulate)")
            return fn(x)

        return call

    state = {"outer_jit": True}

    def timed(fn, x, repeats):
        t0 = time.perf_counter()
        sol = jax.block_until_ready(fn(x))
        first = time.perf_counter() - t0
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            sol = jax.block_until_ready(fn(x))
            walls.append(time.perf_counter() - t0)
        best = min(walls)
        return sol, first, best, walls

    # --- wecjax ensemble -------------------------------------------------------------------
    ensemble = compiled(jax.vmap(one))
    sol, first, best, walls = timed(ensemble, excs, args.repeats)
    codes = np.asarray(sol.result)
    steps, rejected = np.asarray(sol.num_steps), np.asarray(sol.num_rejected_steps)
    failed = np.flatnonzero(codes != 0).tolist()
    ens_rsps = n * T / best
    log("")
    how = "jit(vmap(simulate))" if state["outer_jit"] else "vmap(simulate), solve jitted inside simulate"
    log(f"wecjax ensemble ({how}, default solver Kvaerno3, {n} realizations):")
    log(f"  first call (compile + run) {first:.2f} s; timed calls {', '.join(f'{w:.2f}' for w in walls)} s; "
        f"best {best:.2f} s -> compile ~ {first - best:.2f} s")
    log(f"  {best / n:.3f} s per realization; {ens_rsps:.1f} realization-seconds per wall-second")
    log(f"  steps per realization: mean {steps.mean():.0f}, max {steps.max()}; rejected: mean {rejected.mean():.0f} "
        f"({rejected.sum() / steps.sum():.1%} of steps), max {rejected.max()}")
    if failed:
        log(f"  WARNING: realizations {failed} failed: codes {codes[failed].tolist()}")

    # --- wecjax single realization ---------------------------------------------------------
    exc0 = jax.tree_util.tree_map(lambda a: a[0], excs)
    single = compiled(one)
    sol1, first1, best1, walls1 = timed(single, exc0, args.repeats)
    single_rsps = T / best1
    log(f"wecjax single realization (un-vmapped): first call {first1:.2f} s; timed "
        f"{', '.join(f'{w:.2f}' for w in walls1)} s; best {best1:.3f} s -> compile ~ {first1 - best1:.2f} s; "
        f"{single_rsps:.1f} realization-s/s; {int(sol1.num_steps)} steps ({int(sol1.num_rejected_steps)} rejected)")
    d_single = float(np.max(np.abs(np.asarray(sol1.ys[:, 0]) - np.asarray(sol.ys[0, :, 0]))))
    log(f"  max |X_single - X_ensemble[0]| = {d_single:.2e} m")

    # --- scipy -------------------------------------------------------------------------------
    methods = [m for m in args.methods.split(",") if m]
    ts = np.asarray(sol.ts)[0]  # vmapped: one row per realization, all equal
    x_jax = np.asarray(sol.ys[..., 0])
    scipy_out, x_scipy = {}, {}
    if args.scipy_realizations:
        log("")
        log(f"scipy solve_ivp on {args.scipy_realizations} of the realizations (numpy rhs, FD Jacobian, one process):")
        # The port must be the same function as wecjax's rhs: check at random scaled states.
        f0 = _numpy_model.make_rhs(params, exc0)
        scale = f0.scale
        model = wecjax.Compressible()
        jrhs = jax.jit(lambda t, u: model.rhs(t, u * scale, (params, exc0)) / scale)
        y0_jax = np.asarray(model.initial_state(params))
        rng = np.random.default_rng(0)
        worst = 0.0
        for _ in range(50):
            u = f0.y0 / scale + rng.normal(size=scale.size) * 10.0
            u[0] = rng.uniform(-2.0, 2.0)
            t = rng.uniform(0.0, T)
            a, b = f0(t, u), np.asarray(jrhs(t, u))
            worst = max(worst, float(np.max(np.abs(a - b) / (np.abs(b) + 1e-12 * np.max(np.abs(b)) + 1e-300))))
        y0_diff = float(np.max(np.abs(f0.y0 - y0_jax)))
        log(f"  port check: max relative rhs difference vs wecjax at 50 random states {worst:.1e}; "
            f"max |y0 difference| {y0_diff:.1e}")
        for m in methods:
            walls_m, stats, diffs = [], [], []
            xs = []
            for i in range(args.scipy_realizations):
                exc_i = jax.tree_util.tree_map(lambda a, i=i: a[i], excs)
                f = _numpy_model.make_rhs(params, exc_i)
                u0 = y0_jax / f.scale
                t0 = time.perf_counter()
                r = solve_ivp(f, (0.0, T), u0, method=m, t_eval=ts, rtol=rtol, atol=atol)
                walls_m.append(time.perf_counter() - t0)
                if r.status != 0 or r.y.shape[1] != ts.size:
                    log(f"  WARNING: {m} realization {i}: {r.message}")
                    diffs.append(float("inf"))
                    xs.append(None)
                else:
                    x = r.y[0] * f.scale[0]
                    xs.append(x)
                    diffs.append(float(np.max(np.abs(x - x_jax[i]))))
                stats.append((int(r.nfev), int(r.njev), int(r.nlu)))
            wall = float(np.mean(walls_m))
            scipy_out[m] = {
                "wall_s_per_realization": wall,
                "wall_s": walls_m,
                "realization_seconds_per_wall_second": T / wall,
                "max_abs_X_diff": max(diffs),
                "max_abs_X_diff_per_realization": diffs,
                "nfev": [int(s[0]) for s in stats],
                "njev": [int(s[1]) for s in stats],
                "nlu": [int(s[2]) for s in stats],
            }
            x_scipy[m] = xs
            log(f"  {m:6s}: {wall:7.2f} s per realization ({', '.join(f'{w:.2f}' for w in walls_m)}); "
                f"{T / wall:6.1f} realization-s/s; nfev {[s[0] for s in stats]} njev {[s[1] for s in stats]}; "
                f"max |X_wecjax - X_{m}| = {max(diffs):.2e} m")
        # How far apart are the scipy methods themselves? (the floor for the agreement check)
        spread = {}
        for a, b in itertools.combinations(methods, 2):
            d = [float(np.max(np.abs(xa - xb))) if xa is not None and xb is not None else float("inf")
                 for xa, xb in zip(x_scipy[a], x_scipy[b])]
            spread[f"{a}-{b}"] = max(d)
        if spread:
            log("  scipy methods among themselves: " + ", ".join(f"max |X_{k.replace('-', ' - X_')}| = {v:.2e} m"
                                                                 for k, v in spread.items()))
    else:
        spread, worst, y0_diff = {}, None, None

    best_m = min(scipy_out, key=lambda m: scipy_out[m]["wall_s_per_realization"]) if scipy_out else None
    ratios = {m: ens_rsps / v["realization_seconds_per_wall_second"] for m, v in scipy_out.items()}
    ratios_single = {m: single_rsps / v["realization_seconds_per_wall_second"] for m, v in scipy_out.items()}
    log("")
    log("summary (realization-seconds simulated per wall-second):")
    log(f"  wecjax ensemble {ens_rsps:8.1f}   wecjax single {single_rsps:8.1f}")
    for m, v in scipy_out.items():
        log(f"  scipy {m:6s}    {v['realization_seconds_per_wall_second']:8.1f}   ensemble/{m} = {ratios[m]:.1f}x, "
            f"single/{m} = {ratios_single[m]:.1f}x")
    if best_m:
        log(f"  best scipy: {best_m}; wecjax ensemble / best scipy = {ratios[best_m]:.1f}x "
            f"(compile {first - best:.1f} s not included)")

    load_end = os.getloadavg()[0]
    log(f"1-min load average at the end {load_end:.2f}")
    result = {
        "load_average_at_end": load_end,
        "n_realizations": n,
        "duration_s": T,
        "hs_m": args.hs,
        "tp_s": args.tp,
        "seed": args.seed,
        "rtol": rtol,
        "atol": atol,
        "save_dt_s": save_dt,
        "excitation_build_s": exc_s,
        "wecjax_first_call_s": first,
        "wecjax_compile_s": first - best,
        "wecjax_ensemble_wall_s": best,
        "wecjax_ensemble_walls_s": walls,
        "wecjax_wall_s_per_realization": best / n,
        "wecjax_realization_seconds_per_wall_second": ens_rsps,
        "wecjax_steps": {"mean": float(steps.mean()), "max": int(steps.max()),
                         "rejected_mean": float(rejected.mean()), "rejected_max": int(rejected.max()),
                         "rejected_fraction": float(rejected.sum() / steps.sum())},
        "wecjax_failed_realizations": failed,
        "wecjax_outer_jit": state["outer_jit"],
        "wecjax_single": {"first_call_s": first1, "compile_s": first1 - best1, "wall_s": best1, "walls_s": walls1,
                          "realization_seconds_per_wall_second": single_rsps,
                          "steps": int(sol1.num_steps), "rejected": int(sol1.num_rejected_steps),
                          "max_abs_X_diff_vs_ensemble": d_single},
        "scipy_realizations": args.scipy_realizations,
        "scipy": scipy_out,
        "scipy_method_spread_max_abs_X": spread,
        "numpy_port_max_rel_rhs_diff": worst,
        "best_scipy_method": best_m,
        "speedup_vs_best_scipy": ratios[best_m] if best_m else None,
        "speedup_vs_scipy": ratios,
        "single_speedup_vs_scipy": ratios_single,
        "speedup_vs_compiled": None,
        "wear_profile_error": None,
        **info,  # platform, device_kind, n_devices, cpu_model, nproc, versions
    }
    assert isinstance(result["scipy"], dict)
    if args.json:
        print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
