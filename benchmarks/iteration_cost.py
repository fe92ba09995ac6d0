"""Same-process A/B of the fused solver's cost per loop iteration (one step attempt of every lane).

Whole-ensemble A/B runs (``ensemble_ab.py``) move by 10-30 % from round to round on this shared
machine, which hides a change of a few percent per step. This script measures the loop itself:
one group of ``--lanes`` lanes of the throughput case (Hs = 4.25 m, Tp = 9.5 s, or ``--hs``, ``--tp``; scaled states,
the valve hooks, the radiation block and the model's Jacobian as ``wecjax.montecarlo`` passes
them) is integrated from rest to ``--t-mid`` s with the first solver, and from that state every
solver runs ``--n1`` and then ``--n2`` loop iterations (``integrate_batch``'s ``max_steps``);
the difference of the two walls over ``n2 - n1`` is its time per iteration, free of the compile,
the start and the sample buffer's set-up. The solvers alternate for ``--rounds`` rounds; each
solver's figure is the median over the rounds of its ratio to the first solver's time in the
same round (the order rotates from round to round, as the time of a position in a round drifts).
The first solver is also run a second time under the name "control", whose ratio shows what the
method resolves.

The per-iteration time is what a change to the step's arithmetic changes; a change to the
number of steps shows in the steps printed (and in ``ensemble_accuracy.py``), not here. The
request for loop kernels is made first, as ``wecjax run`` makes it.

    python benchmarks/iteration_cost.py [--solvers fused fused:model_jacobian=False] [--tol 2e-4] [--rounds 30] [--json]

Solver names are those of ``_harness.make_solver`` (with ":field=value,..." overrides).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from wecjax import batched

if not batched.request_loop_kernels():  # before JAX starts its backend
    sys.exit("request_loop_kernels needs a process whose JAX backend has not started")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402


sys.path.insert(0, str(Path(__file__).resolve().parent))
import _harness  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--solvers", nargs="+", default=["fused", "fused:model_jacobian=False"])
    p.add_argument("--tol", type=float, default=2e-4)
    p.add_argument("--lanes", type=int, default=8)
    p.add_argument("--t-mid", type=float, default=100.0, help="start of the timed iterations [s]")
    p.add_argument("--n1", type=int, default=1024)
    p.add_argument("--n2", type=int, default=8192)
    p.add_argument("--rounds", type=int, default=30)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--hs", type=float, default=4.25, help="significant wave height [m]")
    p.add_argument("--tp", type=float, default=9.5, help="peak period [s]")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if not (0 < args.n1 < args.n2 and args.rounds >= 1 and args.t_mid > 0):
        sys.exit("need 0 < n1 < n2, rounds >= 1 and t-mid > 0")
    log = sys.stderr if args.json else sys.stdout
    case = _harness.LoopCase(lanes=args.lanes, seed=args.seed, hs=args.hs, tp=args.tp, t_mid=args.t_mid, n2=args.n2, tol=args.tol)
    names = [*args.solvers, "control"]
    solvers = {name: _harness.make_solver(args.solvers[0] if name == "control" else name, args.tol) for name in names}
    for name, s in solvers.items():
        if not isinstance(s, batched.FusedSolver):
            sys.exit(f"{name!r} is not a fused solver")
    u_mid, h_mid = case.start(solvers[names[0]])
    fns = {name: case.iterations(s) for name, s in solvers.items()}
    steps = {}
    for name, fn in fns.items():
        for m in (args.n1, args.n2):
            sol = jax.block_until_ready(fn(u_mid, h_mid, m))
        if np.any(np.asarray(sol.status) == batched.DONE):
            sys.exit(f"{name}: a lane reached the end within n2 iterations; raise the span")
        steps[name] = _harness.loop_progress(sol)
    times = _harness.rotating_rounds(fns, u_mid, h_mid, args.n1, args.n2, args.rounds)
    ref = np.asarray(times[names[0]])
    out = {
        "tol": args.tol,
        "hs": args.hs,
        "tp": args.tp,
        "lanes": args.lanes,
        "t_mid_s": args.t_mid,
        "n1": args.n1,
        "n2": args.n2,
        "rounds": args.rounds,
        "cpu": _harness.cpu_model(),
        "solvers": {},
    }
    for name in names:
        t = np.asarray(times[name])
        ratio = float(np.median(t / ref))
        out["solvers"][name] = {"us_per_iteration_median": float(np.median(t)), "us_per_iteration": t.tolist(), "median_ratio_to_first": ratio, **steps[name]}
        print(
            f"{name:45s} {np.median(t):6.1f} us per iteration (median of {args.rounds}), {ratio:.3f}x the first's time; "
            f"over the n2 iterations {steps[name]['simulated_s_per_lane']:.1f} s per lane, "
            f"{steps[name]['mean_rejected_per_lane']:.0f} rejected",
            file=log,
        )
    if args.json:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
