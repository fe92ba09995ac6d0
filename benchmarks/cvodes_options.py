"""CasADi + CVODES settings a careful user would try, on the throughput case.

With CasADi's defaults (BDF up to order 5, SUNDIALS's Newton convergence coefficient 0.1)
CVODES stops with "the error test failed repeatedly" on one of the 4 check realizations at
every tolerance from 1e-5 to 1e-7, so ``throughput.py`` found no matched point for it. This script
runs the same realizations (``_harness``: same equations, states, initial state, excitation
table and error against the same 1e-9 reference as ``throughput.py``) with other CVODES
settings, one process per core, and prints for each setting and tolerance how many
realizations finished, the wear-profile error and the realization-s per wall-s.

    python benchmarks/cvodes_options.py --json --reference-cache <copy of results/benchmarks/reference4.npz>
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _harness as hz  # noqa: E402

import wecjax  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402

# _casadi_model.make_integrator's own setting is nonlin_conv_coeff = 1e-3 (chosen here); None
# removes it, leaving CasADi's default (SUNDIALS's coefficient, 0.1 in its documentation).
SETTINGS = {
    "defaults": {"nonlin_conv_coeff": None},
    "max BDF order 2": {"nonlin_conv_coeff": None, "max_multistep_order": 2},
    "max BDF order 3": {"nonlin_conv_coeff": None, "max_multistep_order": 3},
    "max BDF order 4": {"nonlin_conv_coeff": None, "max_multistep_order": 4},
    "max step 0.05 s": {"nonlin_conv_coeff": None, "max_step_size": 0.05},
    "Newton tolerance 0.01": {"nonlin_conv_coeff": 0.01},
    "Newton tolerance 0.001": {"nonlin_conv_coeff": 0.001},
    "Newton tolerance 0.01, max BDF order 3": {"nonlin_conv_coeff": 0.01, "max_multistep_order": 3},
}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=4, help="check realizations (the throughput.py keys)")
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--t-start", type=float, default=500.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-5, 1e-6, 1e-7])
    p.add_argument("--settings", nargs="+", default=list(SETTINGS), help="names from SETTINGS")
    p.add_argument("--processes", type=int, default=os.cpu_count())
    p.add_argument("--reference-cache", default="results/benchmarks/reference4.npz")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731

    params = wecjax.reference_config()
    sea = wecjax.SeaState(4.25, 9.5)
    T, t0s = args.duration, args.t_start
    levels = mc.default_levels(params, 0.05)
    check = jax.random.split(jax.random.PRNGKey(args.seed), args.realizations)
    ref = hz.reference(params, sea, check, levels, T, t0s, cache=args.reference_cache)
    excs = [wecjax.sea_excitation(k, sea, params.body, T) for k in check]
    jobs = hz.foreign_inputs(params, excs, T, t0s, levels)
    rows = []
    for name in args.settings:
        for tol in args.tolerances:
            res, wall = hz.run_pool(hz.casadi_job, [dict(j, rtol=tol, atol=tol, cvodes_options=SETTINGS[name]) for j in jobs], args.processes)
            ok = [r["ok"] for r in res]
            error = hz.errors([r["bore"] for r in res], [r["ring"] for r in res], ref) if all(ok) else float("inf")
            row = {
                "setting": name,
                "options": SETTINGS[name],
                "tol": tol,
                "finished": int(sum(ok)),
                "error": error,
                "wall_s": wall,
                "throughput": len(jobs) * T / wall,
                "messages": [r.get("message", "") for r in res if not r["ok"]],
            }
            rows.append(row)
            log(
                f"{name:22s} tol {tol:7.0e}: {sum(ok)}/{len(ok)} finished, error {error:.2e}, "
                f"{row['throughput']:7.1f} realization-s per wall-s" + (f" ({row['messages'][0][:90]})" if row["messages"] else "")
            )
    record = {
        "date": time.strftime("%Y-%m-%d"),
        "realizations": args.realizations,
        "duration_s": T,
        "t_start_s": t0s,
        "processes": args.processes,
        "rows": rows,
        "machine": {"cpu_model": hz.cpu_model(), "nproc": os.cpu_count()},
    }
    if args.json:
        print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
