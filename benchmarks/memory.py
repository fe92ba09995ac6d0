"""Peak memory of the streaming wear statistics against simulated duration and ensemble size.

The question: does a long or large study fit in memory? Each configuration runs in a fresh
process (``wecjax.montecarlo.ensemble_statistics``, compressible model, Hs = 4.25 m, 50 s
chunks, soft counts on, statistics from min(500 s, D / 3)) and reports its peak resident set
size and wall time (compile included). Memory must not grow with the duration (the statistics
stream; the fused solver holds one ``Batching.solve_length`` of samples, 300 s) and grows
about linearly with the number of realizations. Compare durations of 600 s and more: shorter
records integrate in shorter solves.

    python benchmarks/memory.py --json                        # the headline: 16 x 600, 1500, 3000 s
    python benchmarks/memory.py --configs 16x1500 64x1500 256x1500   # against ensemble size
    python benchmarks/memory.py --configs 2x50                # a quick look
"""

import argparse
import json
import os
import sys

import _harness as hz  # benchmarks/ is sys.path[0]

CHILD = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import wecjax
from wecjax import montecarlo as mc
from wecjax.fused import FusedSolver
n, duration, solver = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
params = wecjax.reference_config()
levels = mc.default_levels(params, 0.02)
settings = mc.StreamSettings(duration=duration, t_start=min(500.0, duration / 3))
keys = jax.random.split(jax.random.PRNGKey(0), n)
t = time.perf_counter()
solver = FusedSolver() if solver == "fused" else None
sums = jax.block_until_ready(mc.ensemble_statistics(params, wecjax.SeaState(4.25, 9.5), keys, levels, settings=settings, solver=solver))
wall = time.perf_counter() - t
print(json.dumps({"realizations": n, "duration_s": duration, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "wall_s": wall, "failed": int((sums.result != 0).sum())}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--solver",
        choices=("fused", "diffrax"),
        default="fused",
        help="FusedSolver() or the vmapped diffrax Kvaerno3 (ensemble_statistics' default without a solver)",
    )
    p.add_argument("--configs", nargs="+", default=["16x600", "16x1500", "16x3000"], metavar="NxD", help="realizations x duration [s], each in its own process")
    hz.add_record_option(p, "memory")
    args = p.parse_args()
    try:
        configs = [(int(n), float(d)) for n, d in (c.lower().split("x") for c in args.configs)]
    except ValueError:
        p.error(f"--configs takes realizations x duration pairs such as 16x1500, got {args.configs}")
    log = sys.stderr if args.json else sys.stdout
    rows = []
    for n, duration in configs:
        row = hz.run_child(CHILD, [n, duration, args.solver], what=f"{n} x {duration:g} s")
        rows.append(row)
        print(
            f"{n:4d} realizations x {duration:6.0f} s: peak RSS {row['peak_rss_mb']:7.0f} MB, wall {row['wall_s']:6.1f} s (incl. compile), {row['failed']} failed",
            file=log,
            flush=True,
        )
    base = rows[0]["peak_rss_mb"]
    ratios = {f"{r['realizations']}x{r['duration_s']:g}": r["peak_rss_mb"] / base for r in rows}
    print(f"peak RSS relative to {rows[0]['realizations']} x {rows[0]['duration_s']:g} s: {ratios}", file=log)
    record = {"runs": rows, "relative_to_first": ratios, "solver": args.solver, "cpu_model": hz.cpu_model(), "nproc": os.cpu_count()}
    if args.record is not None:
        print(f"record: {hz.write_record('memory', record, args.record)}", file=log)
    if args.json:
        print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
