"""Matched accuracy on the whole throughput ensemble, not only on the check realizations.

``throughput.py`` matches accuracy on a few check realizations against a 1e-9 reference (226 s
per realization). This script asks whether the matched tolerances hold on the whole ensemble
it then times (the same keys: ``--realizations`` x 1500 s, Hs = 4.25 m, statistics from 500 s):

* the reference is wecjax's fused Kvaerno4 at ``--ref-tol`` (1e-6 by default; on the 4 check
  realizations it is within 4.6e-7 of the 1e-9 reference, ``work_precision.py``), cross-checked
  by CVODES at the same tolerance;
* each solver at each listed tolerance is compared realization by realization, with the error
  of ``throughput.py`` (the larger of max|dh_b| / max h_b and |dh_ring| / h_ring), and on the
  ensemble mean of the bore profile and ring wear, which is what a wear estimate uses.

With ``--loop-kernels`` the loop-kernel request is made first, as ``throughput.py`` and ``wecjax
run`` do; the "fused" solver then has the loose-tolerance settings above 2e-5 (``wecjax.study.fused_solver``).
``--wecjax-solvers`` names the wecjax solvers to compare (``_harness.make_solver``; the reference is
always "fused").

    python benchmarks/ensemble_accuracy.py [--realizations 64] [--wecjax-tols 1e-4 1e-5]
        [--lsoda-tols 1e-7] [--cvodes-tols 1e-6] [--wecjax-solvers fused fused-kvaerno4-loose]
        [--loop-kernels] [--pin] [--reference-cache ref.npz] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import wecjax  # noqa: E402
from wecjax import batched  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _harness as hz  # noqa: E402


def summary(bores, rings, ref_bores, ref_rings):
    """Per-realization errors (median, 90th percentile, max, how many above 1e-3 and 1e-2) and
    the error of the ensemble means."""
    parts = np.array([hz.wear_error_parts(b, r, rb, rr) for b, r, rb, rr in zip(bores, rings, ref_bores, ref_rings)])
    e_bore, e_ring = parts[:, 0], parts[:, 1]  # the error's two parts apart
    e = parts.max(axis=1)  # hz.wear_error of each realization
    mean = hz.wear_error(np.mean(bores, axis=0), np.mean(rings), np.mean(ref_bores, axis=0), np.mean(ref_rings))
    return {
        "median": float(np.median(e)),
        "p90": float(np.quantile(e, 0.9)),
        "max": float(e.max()),
        "argmax": int(e.argmax()),
        "above_1e-3": int(np.sum(e > 1e-3)),
        "above_1e-2": int(np.sum(e > 1e-2)),
        "ensemble_mean_error": float(mean),
        "median_bore": float(np.median(e_bore)),
        "median_ring": float(np.median(e_ring)),
        "per_realization": e.tolist(),
    }


def reference(args, wecjax_run, log):
    """The reference solve's wear ({"bore", "ring"}), from ``args.reference_cache`` if it holds one
    of the same settings (realizations, duration, start, tolerance, seed, package version; the
    cache does not know of code changes, so delete it after changing the reference's solver),
    else solved (and then written there)."""
    settings = np.array([args.realizations, args.duration, args.t_start, args.ref_tol, args.seed])
    cache = args.reference_cache
    if cache is not None and cache.exists():
        with np.load(cache) as z:
            if np.array_equal(z["settings"], settings) and str(z["version"]) == wecjax.__version__:
                log(f"reference: from {cache}")
                return {"bore": z["bore"], "ring": z["ring"]}
        log(f"reference: {cache} holds other settings; solving again")
    ref = wecjax_run(args.ref_tol)
    log(f"reference: wecjax fused Kvaerno4 at {args.ref_tol:g}, {args.realizations} x {args.duration:g} s, {ref['wall_s']:.1f} s, failed {ref['failed']}")
    if cache is not None:
        np.savez(cache, settings=settings, version=wecjax.__version__, bore=np.asarray(ref["bore"]), ring=np.asarray(ref["ring"]))
    return ref


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=64)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--t-start", type=float, default=500.0)
    p.add_argument("--ref-tol", type=float, default=1e-6)
    p.add_argument("--wecjax-tols", type=float, nargs="*", default=[1e-4, 1e-5])
    p.add_argument("--lsoda-tols", type=float, nargs="*", default=[1e-7])
    p.add_argument("--cvodes-tols", type=float, nargs="*", default=[1e-6])
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--wecjax-solvers", nargs="+", default=["fused"], help="names for _harness.make_solver")
    p.add_argument("--loop-kernels", action="store_true", help="request XLA's whole-loop kernels first, as throughput.py does")
    p.add_argument("--pin", action="store_true", help="pin each pool worker to its own CPU, as throughput.py does")
    p.add_argument("--reference-cache", type=Path, default=None, help="an .npz holding the reference's wear (written if absent, reused if its settings match)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if args.loop_kernels and not batched.request_loop_kernels():  # the pools inherit it
        sys.exit("request_loop_kernels needs a process whose JAX backend has not started")
    log = (lambda *a: print(*a, file=sys.stderr, flush=True)) if args.json else print
    params = wecjax.reference_config()
    sea = wecjax.SeaState(4.25, 9.5)
    T, t0s = args.duration, args.t_start
    levels = mc.default_levels(params, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.realizations)  # throughput.py's ensemble
    record = {
        "realizations": args.realizations,
        "duration_s": T,
        "t_start_s": t0s,
        "ref_tol": args.ref_tol,
        "loop_kernels": args.loop_kernels,
        "pinned": args.pin,
        "machine": {"cpu_model": hz.cpu_model(), "nproc": os.cpu_count(), "load_average_at_start": os.getloadavg()[0]},
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "results": [],
    }

    def wecjax_run(tol, solver="fused"):
        return hz.wecjax_pool(np.asarray(keys), levels, T, t0s, hs=4.25, tp=9.5, tol=tol, solver=solver, processes=args.processes, pin=args.pin)

    ref = reference(args, wecjax_run, log)
    rb, rr = ref["bore"], ref["ring"]

    def report(name, tol, bores, rings, wall, steps=None):
        s = summary(bores, rings, rb, rr)
        record["results"].append({"solver": name, "tol": tol, "wall_s": wall, "steps": steps, **s})
        log(
            f"  {name:8s} {tol:7.0e}: {args.realizations * T / wall:7.1f} realization-s per wall-s, per realization median {s['median']:.1e}, 90 % {s['p90']:.1e}, max {s['max']:.2e} "
            f"(#{s['argmax']}), {s['above_1e-3']} above 1e-3, {s['above_1e-2']} above 1e-2; ensemble mean {s['ensemble_mean_error']:.1e}; "
            f"medians bore {s['median_bore']:.1e}, ring {s['median_ring']:.1e}"
        )

    for solver in args.wecjax_solvers:
        for tol in args.wecjax_tols:
            f = wecjax_run(tol, solver)
            report("wecjax" if solver == "fused" else f"wecjax {solver}", tol, f["bore"], f["ring"], f["wall_s"], f.get("steps"))
    if args.lsoda_tols or args.cvodes_tols:
        excs = [wecjax.sea_excitation(k, sea, params.body, T) for k in keys]
        jobs = hz.foreign_inputs(params, excs, T, t0s, levels)
        for name, fn, tols in (("CVODES", hz.casadi_job, [args.ref_tol, *args.cvodes_tols]), ("LSODA", hz.scipy_job, args.lsoda_tols)):
            for tol in dict.fromkeys(tols):
                extra = {"method": "LSODA"} if name == "LSODA" else {}
                res, wall = hz.run_pool(fn, [dict(j, rtol=tol, atol=tol, **extra) for j in jobs], args.processes)
                if not all(r["ok"] for r in res):
                    log(f"  {name} {tol:g}: {sum(not r['ok'] for r in res)} realizations failed")
                    record["results"].append({"solver": name, "tol": tol, "wall_s": wall, "failed": sum(not r["ok"] for r in res)})
                    continue
                report(name, tol, [r["bore"] for r in res], [r["ring"] for r in res], wall)
    if args.json:
        print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
