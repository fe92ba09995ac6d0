"""Throughput at matched accuracy: wecjax against scipy solve_ivp and CasADi/SUNDIALS CVODES.

The question: how many realization-seconds of the wear study does each solver simulate per
wall-second on this machine's cores, when each is run at the loosest tolerance that gives the
same accuracy?

The case: the compressible reference machine (``wecjax.reference_config()``), Hs = 4.25 m,
Tp = 9.5 s, 1500 s realizations, wear statistics from 500 s, bore levels every 0.05 m. Every
solver integrates the same equations on the same scaled states from the same initial state
under the same excitation table (``_harness.py``):

* **wecjax**: ``montecarlo.ensemble_statistics`` (50 s chunks) with the fused ensemble solver as
  ``wecjax run`` builds it (``_harness.run_solver``), and, as the baseline in the same run,
  diffrax's Kvaerno3 under ``vmap`` (``--wecjax-solvers``). Its throughput is measured on the
  ``--realizations`` ensemble, one process per core, each with its share as one jitted call that
  returns the sums the bore and ring wear are formed from (the median wall of ``--repeats``
  such calls, 3 by default: a call takes seconds where a scipy rung takes minutes, so one slow
  moment of a shared machine would otherwise decide it), the outputs every solver here
  produces (the others form theirs from their samples after the timed solve; XLA drops the
  folds nothing reads). The same ensemble returning every sum ``wecjax run`` reports (spectra,
  blocked periods, ...) is timed too, as ``wecjax_throughput_all_statistics``.
* **scipy** ``solve_ivp`` (``--methods``: LSODA, BDF, Radau) on a numpy port of the right-hand
  side (``_numpy_model.py``), one process per core.
* **CasADi + CVODES** (``_casadi_model.py``, needs ``pip install -e '.[bench]'``): the
  right-hand side as a CasADi expression, its exact Jacobian by CasADi's AD, the Newton
  convergence coefficient tightened to 1e-3 (with CasADi's 0.1 CVODES fails at valve openings);
  one process per core.

Every pool worker of every method is pinned to its own CPU (``--no-pin``: not), and XLA is asked
to compile the fused solver's inner loops whole, as ``wecjax run`` does (``--no-loop-kernels``).

**Matched accuracy.** Each method runs the same ladder of tolerances (``--tolerances``, by
default 1, 2 and 5 per decade from 1e-3 to 1e-8) from loose to tight on the same
``--check-realizations`` keys. The first rung whose error is at most ``--target`` (1 %) is
matched; the method goes on down the ladder while each next rung is matched and faster (a
tighter rung can run faster: LSODA's do on this case), and its fastest matched rung's throughput
is its figure. The error (``--criterion``):

* ``statistical`` (default): the error of the ensemble-mean bore wear-rate profile and ring wear
  over the check realizations (16 by default) against the reference ensemble's, the fused
  Kvaerno4 at 1e-8 on the same keys (cross-checked by CVODES at 1e-10 when CasADi is there);
* ``pathwise``: the largest error of any one check realization's profile or ring wear (4 by
  default) against diffrax's Kvaerno3 at 1e-9. Near 1 % one level crossing that flips decides
  whether a rung passes.

Every rung records both errors and each realization's. A scipy method after the first matched
one is stopped at an unmatched rung where it runs under half that one's speed, on the assumption
that its tighter rungs will not run twice as fast. LSODA's ran 2.6x faster from 1e-3 to 2e-5, so
this can stop a method too early; it stopped none in the headline runs (the record's ``pruned``;
``--no-prune``: every ladder to its match). Compile
and integrator build times are reported apart. ``--json`` prints the record (``speedup_vs_best_scipy``, ``best_scipy_method``,
``speedup_vs_compiled``, ``wear_profile_error``, ``n_realizations``, ...); ``--record`` also
writes it under ``benchmarks/records/throughput/``.

    python benchmarks/throughput.py --json --methods LSODA,BDF          # the headline
    python benchmarks/throughput.py --json --methods LSODA --criterion pathwise
    python benchmarks/throughput.py --duration 100 --t-start 50 --realizations 4 --check-realizations 2 --methods LSODA   # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

import _harness as hz  # noqa: E402  (benchmarks/ is sys.path[0])

import wecjax  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402


LADDER = [1e-3, 5e-4, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6, 5e-7, 2e-7, 1e-7, 5e-8, 2e-8, 1e-8]  # 1, 2 and 5 per decade
CRITERIA = {
    # criterion: (check realizations, reference solver, reference tolerance, reference cache)
    "statistical": (16, "fused", 1e-8, "results/benchmarks/reference_statistical.npz"),
    "pathwise": (4, "Kvaerno3", 1e-9, "results/benchmarks/reference.npz"),
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hs", type=float, default=4.25)
    p.add_argument("--tp", type=float, default=9.5)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--t-start", type=float, default=500.0)
    p.add_argument("--realizations", type=int, default=64, help="wecjax ensemble size for the throughput figure")
    p.add_argument("--repeats", type=int, default=3, help="timed calls of that ensemble after its compile; the median wall is its figure")
    p.add_argument(
        "--wecjax-solvers",
        default="fused",
        help="wecjax solvers, comma-separated; the first is the headline (names of _harness.make_solver: 'fused' is wecjax run's; "
        "'fused,Kvaerno3' adds the vmapped diffrax baseline)",
    )
    p.add_argument("--criterion", choices=tuple(CRITERIA), default="statistical", help="how a rung's error is measured (see above)")
    p.add_argument(
        "--check-realizations", type=int, default=None, help="realizations of the accuracy check, run by every solver (default: 16 statistical, 4 pathwise)"
    )
    p.add_argument("--processes", type=int, default=os.cpu_count(), help="pool size of every method (default: all cores)")
    p.add_argument("--target", type=float, default=0.01, help="matched accuracy: error at most this")
    p.add_argument("--tolerances", type=float, nargs="+", default=LADDER, help="the ladder, loose to tight, the same for every method")
    p.add_argument("--methods", default="LSODA,BDF,Radau", help="scipy methods, comma-separated ('' for none)")
    p.add_argument("--no-casadi", action="store_true")
    p.add_argument(
        "--no-prune",
        action="store_true",
        help="run every scipy method's ladder to its match (by default a later method is stopped at a rung under half the best matched one's speed)",
    )
    p.add_argument("--no-pin", action="store_true", help="do not pin each pool worker (all methods) to its own CPU")
    p.add_argument("--no-loop-kernels", action="store_true", help="do not ask for XLA's whole-loop kernels (as wecjax run does)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--reference-solver", default=None, help="the reference's solver (default: fused statistical, Kvaerno3 pathwise)")
    p.add_argument("--reference-tol", type=float, default=None, help="the reference's tolerance (default: 1e-8 statistical, 1e-9 pathwise)")
    p.add_argument("--reference-cache", default=None, help="where the reference is kept for reuse (default: one file per criterion under results/benchmarks/)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout, the log on stderr")
    hz.add_record_option(p, "throughput")
    args = p.parse_args(argv)
    n_check, ref_solver, ref_tol, ref_cache = CRITERIA[args.criterion]
    args.check_realizations = args.check_realizations or n_check
    args.reference_solver = args.reference_solver or ref_solver
    args.reference_tol = args.reference_tol or ref_tol
    args.reference_cache = args.reference_cache or ref_cache
    if min(args.check_realizations, args.realizations, args.processes, args.repeats) < 1:
        p.error("--realizations, --check-realizations, --processes and --repeats must be at least 1")
    return args


def main(argv=None):
    started = time.perf_counter()
    args = parse_args(argv)
    out = sys.stderr if args.json else sys.stdout
    pin = not args.no_pin
    if not args.no_loop_kernels and not hz.request_loop_kernels():  # as wecjax run does; the pools inherit it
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
    log(
        f"Hs {args.hs} m, Tp {args.tp} s, {T:g} s per realization (statistics from {t0s:g} s); matched: {args.criterion} error at most "
        f"{args.target:g} on {args.check_realizations} check realizations"
    )
    if args.criterion == "statistical" and args.check_realizations < 16:
        log(f"  note: {args.check_realizations} check realizations; the headline's statistical criterion takes at least 16")
    error_of = hz.ensemble_error if args.criterion == "statistical" else hz.errors

    # Tight reference.
    ref = hz.reference(
        params, sea, check, levels, T, t0s, cache=args.reference_cache, solver=args.reference_solver, tol=args.reference_tol, processes=args.processes, pin=pin
    )
    log(
        f"reference (wecjax {args.reference_solver} at {args.reference_tol:g}{', cached' if ref['cached'] else ''}): {ref['wall_s']:.1f} s, "
        f"{ref['steps']:.0f} steps per realization, failed {ref['failed']}"
    )
    if ref["failed"]:
        sys.exit("the reference failed on some realizations")
    excs = [wecjax.sea_excitation(k, sea, params.body, T) for k in check]
    jobs = hz.foreign_inputs(params, excs, T, t0s, levels)
    ports = hz.check_ports(params, excs[0], jobs[0])
    log(
        f"port check at 50 random states, max relative rhs difference from wecjax: numpy {ports['numpy']:.1e}, "
        f"CasADi {'(not installed)' if ports['casadi'] is None else format(ports['casadi'], '.1e')}; initial state {ports['y0']:.1e}"
    )
    rows = []
    cross = None
    if not args.no_casadi:

        def cross_check():
            res, _ = hz.run_pool(hz.casadi_job, [dict(j, rtol=1e-10, atol=1e-10) for j in jobs], args.processes, pin=pin)
            return error_of([r["bore"] for r in res], [r["ring"] for r in res], ref) if all(r["ok"] for r in res) else None

        cross, cached = hz.cached_value(args.reference_cache, "cross_check", (ref["bore"], ref["ring"], args.criterion, casadi.__version__), cross_check)
        if cross is not None:
            log(f"reference cross-check: CVODES at 1e-10 differs from it by {cross:.2e} ({args.criterion} error{', cached' if cached else ''})")

    pruned = {}

    def ladder(name, run, floor=None):
        """The method's rungs from loose to tight as ``hz.ladder_verdict`` says; its matched rung
        (a stop by ``floor`` is recorded in ``pruned``)."""
        best = None
        for tol in args.tolerances:
            r = run(tol)
            row = {"method": name, "tol": tol, **{k: v for k, v in r.items() if k not in ("bore", "ring")}}
            # both errors, and each check realization's: one realization's flipped crossing (~1 %) reads
            # apart from a systematic error of the method
            done = r.get("ok", True) and "bore" in r
            per = hz.realization_errors(r["bore"], r["ring"], ref) if done else None
            row["errors_per_realization"] = per
            row["error_pathwise"] = float("inf") if per is None else max(per)
            row["error_statistical"] = hz.ensemble_error(r["bore"], r["ring"], ref) if done else float("inf")
            row["error"] = row[f"error_{args.criterion}"]
            row["throughput"] = len(check) * T / r["wall_s"]
            rows.append(row)
            log(
                f"  {name:8s} tol {tol:7.0e}: {args.criterion} error {row['error']:.2e} (statistical {row['error_statistical']:.1e}, "
                f"pathwise {row['error_pathwise']:.1e}), {row['throughput']:8.1f} realization-s per wall-s"
                + ("" if r.get("ok", True) else f" (failed: {r.get('message', '')})")
            )
            mine = [x for x in rows if x["method"] == name]
            at, stop, floored = hz.ladder_verdict([(x["error"], x["throughput"]) for x in mine], args.target, floor)
            best = None if at is None else mine[at]
            if floored:
                pruned[name] = {"tol": tol, "throughput": row["throughput"], "floor": floor}
                log(f"  {name}: stopped, under half the best matched scipy method's speed (a tighter rung would have to run twice as fast)")
            if stop:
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

        done = [matched[m]["throughput"] for m in matched if m in args.methods.split(",") and matched[m]]
        matched[method] = ladder(method, run, floor=0.5 * max(done) if done and not args.no_prune else None)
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
        f = hz.wecjax_pool(
            np.asarray(keys), levels, T, t0s, hs=args.hs, tp=args.tp, tol=w["tol"], solver=wsolver, processes=args.processes, pin=pin, repeats=args.repeats
        )
        f["throughput"] = args.realizations * T / f["wall_s"]
        fulls[wname(wsolver)] = {k: v for k, v in f.items() if k not in ("bore", "ring")}
        log(
            f"{wname(wsolver)} ensemble of {args.realizations} at tol {w['tol']:g} on {args.processes} processes: {f['wall_s']:.1f} s "
            f"(median of {', '.join(format(x, '.2f') for x in f['walls_s'])}), "
            f"{f['throughput']:.1f} realization-s per wall-s, compile {f['compile_s']:.1f} s, failed {f['failed']}, "
            f"{f['steps']:.0f} steps per realization"
        )
    w, every = matched["wecjax"], None
    if w is not None:  # the headline ensemble again, returning every sum wecjax run reports
        every = hz.wecjax_pool(
            np.asarray(keys),
            levels,
            T,
            t0s,
            hs=args.hs,
            tp=args.tp,
            tol=w["tol"],
            solver=wsolvers[0],
            processes=args.processes,
            pin=pin,
            repeats=args.repeats,
            statistics="all",
        )
        every["throughput"] = args.realizations * T / every["wall_s"]
        log(f"wecjax ensemble returning all statistics: {every['wall_s']:.1f} s, {every['throughput']:.1f} realization-s per wall-s")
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
        "loop_kernels": hz.loop_kernels_active(),
        "criterion": args.criterion,
        "check_realizations": args.check_realizations,
        "reference": {"solver": args.reference_solver, "tol": args.reference_tol, "wall_s": ref["wall_s"], "steps": ref["steps"]},
        "target_error": args.target,
        "wear_profile_error": w["error"] if w else None,
        "wear_profile_error_statistical": w["error_statistical"] if w else None,
        "wear_profile_error_pathwise": w["error_pathwise"] if w else None,
        "wecjax_tolerance": w["tol"] if w else None,
        "wecjax_throughput": ours,
        "wecjax_throughput_all_statistics": every["throughput"] if every else None,
        "wecjax_walls_s": full["walls_s"] if full else None,  # each timed call; the throughput is from their median
        "wecjax_walls_s_all_statistics": every["walls_s"] if every else None,
        "wecjax_compile_s": full["compile_s"] if full else None,
        "best_scipy_method": scipy_best,
        "best_scipy_throughput": matched[scipy_best]["throughput"] if scipy_best else None,
        "speedup_vs_best_scipy": ours / matched[scipy_best]["throughput"] if scipy_best else None,
        "speedup_vs_compiled": ours / matched["CVODES"]["throughput"] if matched.get("CVODES") else None,
        "speedup_vs_best_scipy_all_statistics": every["throughput"] / matched[scipy_best]["throughput"] if every and scipy_best else None,
        "speedup_vs_compiled_all_statistics": every["throughput"] / matched["CVODES"]["throughput"] if every and matched.get("CVODES") else None,
        "wecjax_solver": wsolvers[0],
        "ensembles": fulls,
        "wecjax_vs_diffrax_kvaerno3": (ours / fulls["wecjax-Kvaerno3"]["throughput"]) if "wecjax-Kvaerno3" in fulls else None,
        "matched": {k: v for k, v in matched.items()},
        "pruned": pruned,
        "reference_cross_check_error": cross,
        "port_check": ports,
        "ladder": rows,
        "machine": info,
        "run_s": time.perf_counter() - started,  # the whole run, reference and compiles included
    }
    log(f"matched accuracy ({args.criterion} error <= {args.target:g}), realization-s per wall-s on {args.processes} processes / cores:")
    for k, v in matched.items():
        log(f"  {k:8s}: " + ("not reached" if v is None else f"tol {v['tol']:g}, error {v['error']:.2e}, {v['throughput']:.1f}"))
    for k, v in fulls.items():
        log(f"  {k} ensemble: {v['throughput']:.1f}")
    if scipy_best:
        log(f"wecjax / best scipy ({scipy_best}): {record['speedup_vs_best_scipy']:.2f}x")
    if record["speedup_vs_compiled"] is not None:
        log(f"wecjax / CVODES: {record['speedup_vs_compiled']:.2f}x")
    if record["speedup_vs_best_scipy_all_statistics"] is not None:
        log(
            f"returning all statistics: {record['speedup_vs_best_scipy_all_statistics']:.2f}x {scipy_best}, {record['speedup_vs_compiled_all_statistics'] or float('nan'):.2f}x CVODES"
        )
    log(f"the whole run: {record['run_s'] / 60:.1f} min")
    if args.record is not None:
        log(f"record: {hz.write_record('throughput', record, args.record)}")
    if args.json:
        print(json.dumps(record, indent=1, default=float))


if __name__ == "__main__":
    main()
