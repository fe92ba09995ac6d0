"""Throughput at matched accuracy: wecjax against scipy solve_ivp and CasADi/SUNDIALS CVODES.

The case of issue 5: the compressible reference machine (``wecjax.reference_config()``),
Hs = 4.25 m, Tp = 9.5 s, 1500 s realizations, wear statistics from 500 s, bore levels every
0.05 m inside the end stops. All solvers integrate the same equations on the same scaled
states under the same excitation table (``_harness.py``):

* **wecjax**: ``montecarlo.ensemble_statistics`` (50 s chunks) with the fused ensemble
  integrator ``wecjax.batched.FusedSolver`` (Kvaerno3, fixed simplified-Newton iterations,
  diffrax's PID controller), and, as the baseline in the same run, with diffrax's Kvaerno3
  (jit + vmap of per-realization solves). The ensemble figure runs one process per core,
  each with its share of the ensemble as one jitted call.
* **scipy** ``solve_ivp`` Radau, BDF, LSODA on a pure-numpy right-hand side
  (``_numpy_model.py``), one process per core (a ``multiprocessing`` pool, as a user with a
  process pool would run it).
* **Pinning.** Every pool worker (all methods) is pinned to its own CPU unless ``--no-pin``.
  For wecjax this matters: an unpinned JAX process spreads its tiny XLA kernels over the
  machine's threads, and the 2-process ensemble ran 1.48x faster pinned
  (``ensemble_ab.py``); scipy and CVODES workers are single-threaded anyway.
* **Loop kernels.** As ``wecjax run`` does, XLA is asked to compile the fused solver's inner
  loops as one kernel each (``wecjax.batched.request_loop_kernels``, ``loop_kernels.py``)
  unless ``--no-loop-kernels``.
* **CasADi + CVODES** (``_casadi_model.py``): the right-hand side as a CasADi expression,
  the excitation as a CasADi B-spline interpolant, the exact Jacobian by CasADi's AD, the
  Newton convergence coefficient tightened to 1e-3 (with the default 0.1 it fails on some
  realizations: ``cvodes_options.py``); one process per core as well.

Accuracy: every run's bore wear-rate profile and ring wear are compared with a
tight-tolerance reference (wecjax, Kvaerno3, rtol = atol = 1e-9; cross-checked against
CVODES at 1e-10) on the ``--check-realizations`` realizations; the error is the larger of
max|dh_b| / max h_b and |d h_ring| / h_ring. For each method the tolerances
``--tolerances`` are tried from loose to tight and the first whose error is below
``--target`` is the matched one; each rung also records (and prints) every check realization's
error, since one flipped level crossing moves one realization by about 1 % (benchmarks/README.md,
"What the flip is"). Throughput is realization-seconds simulated per wall-second
(compile and integrator build reported apart); the wecjax figure is re-measured at its
matched tolerance on the full ``--realizations`` ensemble. (Kvaerno4 and Kvaerno5 exhaust
their step budget at 1e-9 on this problem, so the reference uses Kvaerno3.)

    python benchmarks/throughput.py --json > throughput.json   # ~20 min here
    python benchmarks/throughput.py --duration 300 --t-start 100 --realizations 8   # quick look
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _harness as hz  # noqa: E402

import wecjax  # noqa: E402
from wecjax import batched  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hs", type=float, default=4.25)
    p.add_argument("--tp", type=float, default=9.5)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--t-start", type=float, default=500.0)
    p.add_argument("--realizations", type=int, default=64, help="wecjax ensemble size for the throughput figure")
    p.add_argument(
        "--wecjax-solvers",
        default="fused,Kvaerno3",
        help="wecjax solvers, comma-separated; the first is the headline ('fused' = wecjax.batched.FusedSolver, "
        "'fused-rodas3', or a diffrax / wecjax.solvers name)",
    )
    p.add_argument("--check-realizations", type=int, default=2, help="realizations for the accuracy check and the foreign solvers")
    p.add_argument("--processes", type=int, default=os.cpu_count(), help="scipy/CasADi pool size (default: all cores)")
    p.add_argument("--target", type=float, default=0.01, help="matched accuracy: wear-profile error at most this")
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8])
    p.add_argument("--methods", default="LSODA,BDF,Radau", help="scipy methods, comma-separated ('' for none)")
    p.add_argument("--no-casadi", action="store_true")
    p.add_argument("--no-pin", action="store_true", help="do not pin each pool worker (all methods) to its own CPU")
    p.add_argument("--no-loop-kernels", action="store_true", help="leave XLA's small-while-loop threshold at its default (wecjax.batched.request_loop_kernels)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--reference-cache", default="results/benchmarks/reference.npz", help="where the tight reference is kept for reuse")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout, the log on stderr")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    out = sys.stderr if args.json else sys.stdout
    pin = not args.no_pin
    if not args.no_loop_kernels and not batched.request_loop_kernels():  # as wecjax run does; the pools inherit it
        sys.exit("request_loop_kernels needs a process whose JAX backend has not started")

    def log(*a):
        print(*a, file=out, flush=True)

    info = {
        "cpu_model": hz.cpu_model(),
        "nproc": os.cpu_count(),
        "load_average_at_start": os.getloadavg()[0],
        "versions": {
            "python": platform.python_version(),
            "jax": jax.__version__,
            "diffrax": diffrax.__version__,
            "equinox": eqx.__version__,
            "numpy": np.__version__,
            "scipy": scipy.__version__,
        },
    }
    try:
        import casadi

        info["versions"]["casadi"] = casadi.__version__
    except ImportError:
        args.no_casadi = True
    log(f"CPU {info['cpu_model']}, nproc {info['nproc']}, load average {info['load_average_at_start']:.2f}; {info['versions']}")
    params = wecjax.reference_config()
    sea = wecjax.SeaState(args.hs, args.tp)
    T, t0s = args.duration, args.t_start
    levels = mc.default_levels(params, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.realizations)
    check = jax.random.split(jax.random.PRNGKey(args.seed), args.check_realizations)  # the same as work_precision.py's
    log(f"Hs {args.hs} m, Tp {args.tp} s, {T:g} s per realization (statistics from {t0s:g} s); target wear-profile error {args.target:g}")

    # Tight reference.
    ref = hz.reference(params, sea, check, levels, T, t0s, cache=args.reference_cache)
    log(
        f"reference (wecjax Kvaerno3, 1e-9{', cached' if ref['cached'] else ''}): {ref['wall_s']:.1f} s, {ref['steps']:.0f} steps per realization, failed {ref['failed']}"
    )
    excs = [wecjax.sea_excitation(k, sea, params.body, T) for k in check]
    jobs = hz.foreign_inputs(params, excs, T, t0s, levels)
    ports = hz.check_ports(params, excs[0], jobs[0])
    log(
        f"port check at 50 random states, max relative rhs difference from wecjax: numpy {ports['numpy']:.1e}, "
        f"CasADi {ports['casadi']:.1e}; initial state {ports['y0']:.1e}"
    )
    rows = []
    cross = None
    if not args.no_casadi:
        res, _ = hz.run_pool(hz.casadi_job, [dict(j, rtol=1e-10, atol=1e-10) for j in jobs], args.processes, pin=pin)
        if all(r["ok"] for r in res):
            cross = hz.errors([r["bore"] for r in res], [r["ring"] for r in res], ref)
            log(f"reference cross-check: CVODES at 1e-10 differs from it by {cross:.2e} (wear-profile error)")

    def ladder(name, run):
        best = None
        for tol in args.tolerances:
            r = run(tol)
            row = {"method": name, "tol": tol, **{k: v for k, v in r.items() if k not in ("bore", "ring")}}
            # each check realization's error: one realization's flipped crossing (~1 %) reads apart from a
            # systematic error of the method
            per = hz.realization_errors(r["bore"], r["ring"], ref) if r.get("ok", True) and "bore" in r else None
            row["errors_per_realization"] = per
            row["error"] = float("inf") if per is None else max(per)
            row["throughput"] = len(check) * T / r["wall_s"]
            rows.append(row)
            each = "" if per is None else " (" + ", ".join(f"{e:.1e}" for e in per) + ")"
            log(
                f"  {name:8s} tol {tol:7.0e}: error {row['error']:.2e}{each}, {row['throughput']:8.1f} realization-s per wall-s"
                + ("" if r.get("ok", True) else f" (failed: {r.get('message', '')})")
            )
            if row["error"] <= args.target:
                best = row
                break
        return best

    matched = {}
    wsolvers = [w for w in args.wecjax_solvers.split(",") if w]
    wname = lambda w: "wecjax" if w == wsolvers[0] else f"wecjax-{w}"  # noqa: E731
    for wsolver in wsolvers:
        matched[wname(wsolver)] = ladder(
            wname(wsolver), lambda tol, w=wsolver: hz.wecjax_wear(params, sea, check, levels, T, t0s, rtol=tol, atol=tol, solver=w)
        )
    for method in [m for m in args.methods.split(",") if m]:

        def run(tol, method=method):
            res, wall = hz.run_pool(hz.scipy_job, [dict(j, method=method, rtol=tol, atol=tol) for j in jobs], args.processes, pin=pin)
            ok = all(r["ok"] for r in res)
            return (
                {
                    "ok": ok,
                    "wall_s": wall,
                    "bore": [r.get("bore") for r in res],
                    "ring": [r.get("ring") for r in res],
                    "message": "; ".join(r.get("message", "") for r in res if not r["ok"]),
                }
                if ok
                else {"ok": False, "wall_s": wall, "message": res[0].get("message", "")}
            )

        matched[method] = ladder(method, run)
    if not args.no_casadi:

        def run_c(tol):
            res, wall = hz.run_pool(hz.casadi_job, [dict(j, rtol=tol, atol=tol) for j in jobs], args.processes, pin=pin)
            ok = all(r["ok"] for r in res)
            out = {"ok": ok, "wall_s": wall, "build_s": float(np.mean([r["build_s"] for r in res]))}
            if ok:
                out.update(bore=[r["bore"] for r in res], ring=[r["ring"] for r in res])
            return out

        matched["CVODES"] = ladder("CVODES", run_c)

    # wecjax throughput on the full ensemble at its matched tolerance, one process per core.
    fulls = {}
    for wsolver in wsolvers:
        w = matched[wname(wsolver)]
        if w is None:
            continue
        f = hz.wecjax_pool(np.asarray(keys), levels, T, t0s, hs=args.hs, tp=args.tp, tol=w["tol"], solver=wsolver, processes=args.processes, pin=pin)
        f["throughput"] = args.realizations * T / f["wall_s"]
        fulls[wname(wsolver)] = {k: v for k, v in f.items() if k not in ("bore", "ring")}
        log(
            f"{wname(wsolver)} ensemble of {args.realizations} at tol {w['tol']:g} on {args.processes} processes: {f['wall_s']:.1f} s, "
            f"{f['throughput']:.1f} realization-s per wall-s, compile {f['compile_s']:.1f} s, failed {f['failed']}, "
            f"{f['steps']:.0f} steps per realization"
        )
    w = matched["wecjax"]
    full = fulls.get("wecjax")
    scipy_best = max((m for m in args.methods.split(",") if m and matched.get(m)), key=lambda m: matched[m]["throughput"], default=None)
    ours = full["throughput"] if full else float("nan")
    record = {
        "n_realizations": args.realizations,
        "duration_s": T,
        "t_start_s": t0s,
        "hs": args.hs,
        "tp": args.tp,
        "processes": args.processes,
        "pinned": pin,
        "loop_kernels": batched.loop_kernels_active(),
        "target_error": args.target,
        "wear_profile_error": w["error"] if w else None,
        "wecjax_tolerance": w["tol"] if w else None,
        "wecjax_throughput": ours,
        "wecjax_compile_s": full["compile_s"] if full else None,
        "best_scipy_method": scipy_best,
        "best_scipy_throughput": matched[scipy_best]["throughput"] if scipy_best else None,
        "speedup_vs_best_scipy": ours / matched[scipy_best]["throughput"] if scipy_best else None,
        "speedup_vs_compiled": ours / matched["CVODES"]["throughput"] if matched.get("CVODES") else None,
        "wecjax_solver": wsolvers[0],
        "ensembles": fulls,
        "wecjax_vs_diffrax_kvaerno3": (ours / fulls["wecjax-Kvaerno3"]["throughput"]) if "wecjax-Kvaerno3" in fulls else None,
        "matched": {k: v for k, v in matched.items()},
        "reference_cross_check_error": cross,
        "port_check": ports,
        "ladder": rows,
        "machine": info,
    }
    log("matched accuracy (error <= target), realization-s per wall-s on " + f"{args.processes} processes / cores:")
    for k, v in matched.items():
        log(f"  {k:8s}: " + ("not reached" if v is None else f"tol {v['tol']:g}, error {v['error']:.2e}, {v['throughput']:.1f}"))
    for k, v in fulls.items():
        log(f"  {k} ensemble: {v['throughput']:.1f}")
    if scipy_best:
        log(f"wecjax / best scipy ({scipy_best}): {record['speedup_vs_best_scipy']:.2f}x")
    if record["speedup_vs_compiled"] is not None:
        log(f"wecjax / CVODES: {record['speedup_vs_compiled']:.2f}x")
    if args.json:
        print(json.dumps(record, indent=1, default=float))


if __name__ == "__main__":
    main()
