"""Lanes per fused batch: one ensemble integrated as one batch against groups of fewer lanes.

``FusedSolver.max_lanes`` = L splits an ensemble into groups of at most L lanes, integrated one
after another. With loop kernels (``loop_kernels.py``) a step's arrays, (13, 13, L) for the
Jacobian and the Newton matrix's inverse, stay in the L1 cache when L is small, and fewer lanes
wait at the end of each solve for the slowest one. Each row is a fresh process pinned to one CPU
with loop kernels requested, as ``throughput.py``'s pool workers run: the streaming statistics of
the same ``--realizations`` x ``--duration`` s (Hs = 4.25 m, statistics from ``--t-start``,
fused Kvaerno4, tol 1e-4, ``steps_per_write`` 32) for each ``--max-lanes`` ("none": one batch),
the fastest of ``--repeats`` calls after the compile. Printed: wall, realization-seconds per
wall-second, the ratio against one batch, and the largest wear difference from one batch (a
lane's solution does not depend on the others, so only rounding may differ).

    python benchmarks/lanes.py [--realizations 32] [--duration 300] [--max-lanes none 32 16 8 4] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _harness import run_child  # noqa: E402

CHILD = r"""
import json, os, sys
os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
from wecjax import batched
batched.request_loop_kernels()
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import wecjax
from _harness import wecjax_wear
n, duration, t_start, lanes, repeats = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), sys.argv[4], int(sys.argv[5])
solver = batched.FusedSolver(method="kvaerno4", steps_per_write=32, max_lanes=None if lanes == "none" else int(lanes))
params = wecjax.reference_config()
keys = np.asarray(jax.random.split(jax.random.PRNGKey(0), n))
levels = np.asarray(wecjax.montecarlo.default_levels(params, 0.05))
out = wecjax_wear(params, wecjax.SeaState(4.25, 9.5), keys, levels, duration, t_start, rtol=1e-4, atol=1e-4, solver=solver,
                  repeats=repeats)
print(json.dumps({"max_lanes": lanes, "wall_s": out["wall_s"], "compile_s": out["compile_s"], "steps": out["steps"],
                  "failed": out["failed"], "throughput": n * duration / out["wall_s"], "bore": np.asarray(out["bore"]).tolist(),
                  "ring": np.asarray(out["ring"]).tolist()}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=32)
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--t-start", type=float, default=100.0)
    p.add_argument("--max-lanes", nargs="+", default=["none", "32", "16", "8", "4"])
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if not hasattr(os, "sched_setaffinity"):
        sys.exit("needs os.sched_setaffinity (Linux)")
    log = sys.stderr if args.json else sys.stdout
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    rows = [run_child(CHILD, [args.realizations, args.duration, args.t_start, lanes, args.repeats], env, what=f"max_lanes {lanes}") for lanes in args.max_lanes]
    import numpy as np

    base = rows[0]
    for r in rows:
        bore, ring = np.asarray(r.pop("bore")), np.asarray(r.pop("ring"))
        if r is base:
            ref_bore, ref_ring = bore, ring
        r["speedup"] = r["throughput"] / base["throughput"]
        r["max_wear_difference"] = float(
            max(np.max(np.abs(bore - ref_bore) / np.max(ref_bore, axis=1, keepdims=True)), np.max(np.abs(ring - ref_ring) / ref_ring))
        )
        print(
            f"max_lanes {r['max_lanes']:>4}: {r['wall_s']:.3f} s, {r['throughput']:.0f} realization-s per wall-s "
            f"(x{r['speedup']:.2f}), compile {r['compile_s']:.1f} s, {r['steps']:.0f} steps per realization, "
            f"wear difference from one batch {r['max_wear_difference']:.1e}",
            file=log,
            flush=True,
        )
    if args.json:
        print(
            json.dumps(
                {
                    "runs": rows,
                    "realizations": args.realizations,
                    "duration_s": args.duration,
                    "t_start_s": args.t_start,
                    "tolerance": 1e-4,
                    "method": "kvaerno4",
                    "nproc": os.cpu_count(),
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
