"""Same-run A/B of wecjax solvers on the throughput benchmark's ensemble.

The throughput figure of ``throughput.py`` moves by up to ~28 % between runs an hour apart on
this shared machine, so a change to the fused solver is judged here instead: the same ensemble
(Hs = 4.25 m, Tp = 9.5 s, ``--realizations`` x ``--duration`` s, statistics from 500 s, one
process per core, as ``throughput.py`` times it: ``_harness.wecjax_pool``), the solvers
alternating for ``--rounds`` rounds, each timed after its own compile. Prints each solver's
realization-s per wall-s per round, its median, the median ratio to the first solver, and
whether the wear profiles agree (the largest wear error between the two, as in throughput.py).

    python benchmarks/ensemble_ab.py [--solvers fused-full-jacobian fused] [--tol 1e-4] [--rounds 3] [--json]

Solver names are those of ``_harness.make_solver``; "+pin" after one pins each worker process to its own
CPU (``_harness.wecjax_pool(pin=True)``), e.g. ``--solvers fused fused+pin``; "@TOL" after the name runs that
solver at its own tolerance instead of ``--tol`` (to compare solvers at their matched tolerances), e.g.
``--solvers fused@2e-5+pin fused-tight@1e-4+pin``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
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


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--solvers", nargs="+", default=["fused-full-jacobian", "fused"])
    p.add_argument("--realizations", type=int, default=64)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--t-start", type=float, default=500.0)
    p.add_argument("--tol", type=float, default=1e-4)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--no-loop-kernels", action="store_true", help="leave XLA's small-while-loop threshold at its default (throughput.py requests the loop kernels)"
    )
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if not args.no_loop_kernels and not batched.request_loop_kernels():  # as throughput.py does; the pools inherit it
        sys.exit("request_loop_kernels needs a process whose JAX backend has not started")
    log = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    load = os.getloadavg()[0]
    params = wecjax.reference_config()
    levels = mc.default_levels(params, 0.05)
    keys = np.asarray(jax.random.split(jax.random.PRNGKey(args.seed), args.realizations))
    T = args.duration
    runs = {s: [] for s in args.solvers}
    wear = {}
    for r in range(args.rounds):
        for s in args.solvers:
            name, _, flag = s.partition("+")
            name, _, tol = name.partition("@")
            f = hz.wecjax_pool(
                keys, levels, T, args.t_start, hs=4.25, tp=9.5, tol=float(tol) if tol else args.tol, solver=name, processes=args.processes, pin=flag == "pin"
            )
            thr = args.realizations * T / f["wall_s"]
            runs[s].append(
                {
                    "throughput": thr,
                    "wall_s": f["wall_s"],
                    "compile_s": f["compile_s"],
                    "steps": f["steps"],
                    "failed": f["failed"],
                    "time": time.strftime("%H:%M:%S"),
                }
            )
            wear[s] = (f["bore"], f["ring"])
            log(
                f"round {r + 1} {s:24s} {thr:8.1f} realization-s per wall-s ({f['wall_s']:.1f} s, compile {f['compile_s']:.1f} s, "
                f"{f['steps']:.0f} steps per realization, failed {f['failed']})"
            )
    base = args.solvers[0]
    med = {s: statistics.median(x["throughput"] for x in v) for s, v in runs.items()}
    ratios = {s: med[s] / med[base] for s in args.solvers}
    ref = {"bore": wear[base][0], "ring": wear[base][1]}
    diffs = {s: hz.errors(wear[s][0], wear[s][1], ref) for s in args.solvers}
    for s in args.solvers:
        log(f"{s:24s} median {med[s]:8.1f}, {ratios[s]:.3f}x {base}; wear error against {base}: {diffs[s]:.2e}")
    if args.json:
        print(
            json.dumps(
                {
                    "realizations": args.realizations,
                    "duration_s": T,
                    "tol": args.tol,
                    "processes": args.processes,
                    "loop_kernels": batched.loop_kernels_active(),
                    "runs": runs,
                    "median_throughput": med,
                    "ratio_to_first": ratios,
                    "wear_error_to_first": diffs,
                    "machine": {"cpu_model": hz.cpu_model(), "nproc": os.cpu_count(), "load_average_at_start": load},
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
