"""Same-run A/B of two checkouts of wecjax on the throughput benchmark's fused ensemble.

``ensemble_ab.py`` compares solver settings within one checkout; this compares two versions of
the code (e.g. the commit before a change, checked out with ``git worktree add /tmp/old
<commit>``). Each round runs, for each checkout in turn, one fresh process pinned to one CPU
with that checkout first on ``PYTHONPATH``: the fused ensemble of ``throughput.py`` (Hs =
4.25 m, Tp = 9.5 s, ``--realizations`` x ``--duration`` s, statistics from 500 s, Kvaerno4 at
``--tol`` as ``wecjax run`` builds it, loop kernels), compiled once and then timed
``--repeats`` times. Prints each checkout's realization-s per wall-s (fastest call) per round,
the median ratio of this checkout to the baseline, the mean step attempts per lane and the
mean ring wear (so that a change of the numbers shows too).

With ``--gradient`` each child instead times the reverse-mode design gradient of
``gradient.py`` (its ``fused-plain-reverse`` solver: ``wecjax.design.value_and_grad`` of the
soft-count wear objective, all 7 design parameters, ``--realizations`` x ``--duration`` s at
rtol = atol = 1e-6), and prints the objective and the gradient's largest component instead.

    python benchmarks/code_ab.py --baseline /tmp/old [--realizations 8] [--duration 1500] [--rounds 2] [--gradient] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, sys, time
from wecjax import batched
batched.request_loop_kernels()
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import wecjax
from wecjax import montecarlo as mc
from wecjax.study import fused_solver
nr, T, tol, repeats = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
params = wecjax.reference_config()
sea = wecjax.SeaState(4.25, 9.5)
levels = mc.default_levels(params, 0.05)
keys = jax.random.split(jax.random.PRNGKey(0), nr)
import _harness as hz  # this checkout's harness, the same for both trees
settings = hz.stream_settings(T, 500.0, rtol=tol, atol=tol)
solver = fused_solver("compressible", tol)
fn = jax.jit(lambda p, k: mc.ensemble_statistics(p, sea, k, levels, settings=settings, solver=solver))
t = time.perf_counter(); s = jax.block_until_ready(fn(params, keys)); first = time.perf_counter() - t
walls = []
for _ in range(repeats):
    t = time.perf_counter(); s = jax.block_until_ready(fn(params, keys)); walls.append(time.perf_counter() - t)
print(json.dumps({"wecjax": wecjax.__file__, "first_call_s": first, "walls_s": walls, "rs_per_s": nr * T / min(walls),
                  "mean_steps": float(np.mean(s.num_steps)), "mean_ring": float(np.mean(s.ring)),
                  "failed": int(np.sum(s.result != 0))}))
"""

GRADIENT_CHILD = r"""
import json, sys, time
from wecjax import batched
batched.request_loop_kernels()
import jax
jax.config.update("jax_enable_x64", True)
import equinox as eqx
import wecjax
from wecjax import design as dz
nr, T, repeats = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[4])
import _harness as hz  # this checkout's harness, the same for both trees
base = wecjax.reference_config()
obj = hz.design_objective(base, T)
keys = jax.random.split(jax.random.PRNGKey(0), nr)
solver = hz.gradient_solver("fused-plain-reverse")
fn = eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, base, solver=solver))
d = dz.Design.of(base)
t = time.perf_counter(); out = jax.block_until_ready(fn(d)); first = time.perf_counter() - t
walls = []
for _ in range(repeats):
    t = time.perf_counter(); out = jax.block_until_ready(fn(d)); walls.append(time.perf_counter() - t)
(j, aux), g = out
grad = {k: float(v) for k, v in g.u.items()}
print(json.dumps({"wecjax": wecjax.__file__, "first_call_s": first, "walls_s": walls, "rs_per_s": nr * T / min(walls),
                  "objective": float(j), "gradient": grad, "failed": int(aux["failed"])}))
"""


def run(tree: Path, args) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tree), str(HERE / "benchmarks")]))
    cmd = [
        "taskset",
        "-c",
        str(args.cpu),
        sys.executable,
        "-c",
        GRADIENT_CHILD if args.gradient else CHILD,
        str(args.realizations),
        str(args.duration),
        str(args.tol),
        str(args.repeats),
    ]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd="/")
    row = json.loads(out.stdout.strip().splitlines()[-1])
    if not row["wecjax"].startswith(str(tree)):
        sys.exit(f"the child imported {row['wecjax']}, not the checkout {tree}")
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--baseline", required=True, type=Path, help="the other checkout's root (holding wecjax/)")
    p.add_argument("--realizations", type=int, default=8)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--tol", type=float, default=1e-4)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--cpu", type=int, default=1, help="the CPU each child is pinned to")
    p.add_argument("--gradient", action="store_true", help="time the reverse-mode design gradient (gradient.py's fused-plain-reverse) instead")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    trees = {"baseline": args.baseline.resolve(), "this": HERE}
    for name, tree in trees.items():
        if not (tree / "wecjax" / "__init__.py").exists():
            sys.exit(f"{name}: no wecjax package under {tree}")
    out = sys.stderr if args.json else sys.stdout
    rows = []
    for r in range(args.rounds):
        for name, tree in trees.items():
            row = run(tree, args) | {"round": r, "code": name}
            rows.append(row)
            if args.gradient:
                what = f"objective {row['objective']:.9e}, largest gradient component {max(row['gradient'].values(), key=abs):.9e}"
            else:
                what = f"steps {row['mean_steps']:.0f}, ring {row['mean_ring']:.6e}"
            print(
                f"round {r} {name:8s} {row['rs_per_s']:8.0f} realization-s per wall-s, {what}, compile+first {row['first_call_s']:.1f} s", file=out, flush=True
            )
    ratios = [t["rs_per_s"] / b["rs_per_s"] for b, t in zip(rows[0::2], rows[1::2])]
    summary = {"ratio_per_round": ratios, "median_ratio": statistics.median(ratios)}
    print(f"this / baseline: {' '.join(f'{x:.3f}' for x in ratios)} (median {summary['median_ratio']:.3f})", file=out)
    if args.json:
        print(json.dumps({"rows": rows, **summary, "settings": vars(args) | {"baseline": str(args.baseline)}}, indent=1, default=str))


if __name__ == "__main__":
    main()
