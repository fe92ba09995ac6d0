"""Peak memory of the streaming wear statistics against simulated duration and ensemble size.

Each configuration runs in a fresh subprocess (wecjax.montecarlo.ensemble_statistics, compressible
model, Hs = 4.25 m, 50 s chunks, soft counts on) and reports its peak resident set size. Memory
should not grow with the duration (the statistics stream) and should grow about linearly with
the number of realizations. ``--full`` adds the 256 x 1500 s run of issue 3 (~20 min here).

    python benchmarks/memory.py [--json] [--full] [--solver fused] [--configs 16x600 16x1500 16x3000]

The default configurations' 100 s and 400 s runs integrate in one 100 s and two 200 s solves,
the longer ones in 300 s solves (``FusedSolver.solve_length``), so the fairest check of the
duration is between runs of 600 s and more.
"""

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import wecjax
from wecjax import montecarlo as mc
n, duration, solver = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
params = wecjax.reference_config()
levels = mc.default_levels(params, 0.02)
settings = mc.StreamSettings(duration=duration, t_start=min(500.0, duration / 3))
keys = jax.random.split(jax.random.PRNGKey(0), n)
t = time.perf_counter()
solver = wecjax.batched.FusedSolver() if solver == "fused" else None
sums = jax.block_until_ready(mc.ensemble_statistics(params, wecjax.SeaState(4.25, 9.5), keys, levels, settings=settings, solver=solver))
wall = time.perf_counter() - t
print(json.dumps({"realizations": n, "duration_s": duration, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "wall_s": wall, "failed": int((sums.result != 0).sum())}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--json", action="store_true")
    p.add_argument("--full", action="store_true", help="also run 256 realizations x 1500 s")
    p.add_argument(
        "--solver",
        choices=("diffrax", "fused"),
        default="diffrax",
        help="the vmapped diffrax path (ensemble_statistics' default) or wecjax.batched.FusedSolver",
    )
    p.add_argument("--configs", nargs="+", metavar="NxD", help="realizations x duration [s] to run instead of the default 16x100 16x400 16x1500 64x100")
    args = p.parse_args()
    if args.configs:
        try:
            configs = [(int(n), float(d)) for n, d in (c.lower().split("x") for c in args.configs)]
        except ValueError:
            p.error(f"--configs takes realizations x duration pairs such as 16x1500, got {args.configs}")
    else:
        configs = [(16, 100.0), (16, 400.0), (16, 1500.0), (64, 100.0)]
    configs += [(256, 1500.0)] if args.full else []
    rows = []
    for n, duration in configs:
        out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(duration), args.solver], capture_output=True, text=True, check=True)
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(
            f"{n:4d} realizations x {duration:6.0f} s: peak RSS {row['peak_rss_mb']:7.0f} MB, wall {row['wall_s']:6.1f} s (incl. compile), "
            f"{row['failed']} failed",
            file=sys.stderr if args.json else sys.stdout,
            flush=True,
        )
    base = rows[0]["peak_rss_mb"]
    ratios = {f"{r['realizations']}x{r['duration_s']:.0f}": r["peak_rss_mb"] / base for r in rows}
    print(f"peak RSS relative to {rows[0]['realizations']} x {rows[0]['duration_s']:g} s: {ratios}", file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps({"runs": rows, "relative_to_first": ratios}, indent=1))


if __name__ == "__main__":
    main()
