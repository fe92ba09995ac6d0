"""The fused solver with and without its valve-aware Newton iteration (FusedSolver.low_rank_newton).

One fused solve of ``--batch`` lanes x ``--duration`` s from rest (reference machine,
Hs = 4.25 m, ``--method``), at each tolerance, with the Newton matrix
(a) fixed at the step's start;
(b) corrected at every iteration for the check valves' slopes at the iterate
    (``Compressible.low_rank_jacobian``, Sherman-Morrison), with no step cut at the valves' kinks;
(c) corrected, and each Newton step that would take a valve across its kink cut short there
    (``FusedSolver(cut_at_switches=True)``, ``batched._newton``);
(d) as (c) with up to ``--more-iterations`` Newton iterations per stage (the first 3 always), as
    ``wecjax run`` does;
(e) as (d), and a step across a valve switch accepted only if its samples' interpolant matches
    its interior stage (``FusedSolver.check_samples_at_switches``).
Reported for each: the wall time, the mean and largest step attempts per lane (the largest sets
a lockstep batch's iterations), rejections, and the largest sample difference from a solve at
1e-9 with the fixed matrix (scaled states: MPa for pressures). The wall is the fastest of
``--repeats`` calls (the machine is shared and single 2 s timings vary by 30 %). Without loop
kernels (``request_loop_kernels``), as one batch: the step counts, not the walls, are the point.

    python benchmarks/valve_newton.py [--batch 64] [--duration 50] [--tolerances 1e-3 1e-5 1e-6] [--json]
"""

import argparse
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from wecjax import batched  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from profile_fused import fused_case, timed_solve  # noqa: E402  (the same case as the step profile)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--duration", type=float, default=50.0)
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-3, 1e-5, 1e-6])
    p.add_argument("--repeats", type=int, default=5, help="timed calls per configuration; the fastest is reported")
    p.add_argument("--method", default="kvaerno4", help="FusedSolver.method")
    p.add_argument("--more-iterations", type=int, default=5, help="Newton iterations at most in (d)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout

    variants = {
        "fixed": (False, True, 3),
        "valve-aware, no cut": (True, False, 3),
        "valve-aware + cut": (True, True, 3),
        f"valve-aware + cut, up to {args.more_iterations} iterations": (True, True, args.more_iterations),
        "the same, samples checked at switches": (True, True, -args.more_iterations),
    }

    def run(tol, corrected, cut, iterations):
        solver = batched.FusedSolver(
            method=args.method, low_rank_newton=corrected, newton_iterations=abs(iterations), cut_at_switches=cut, check_samples_at_switches=iterations < 0
        )
        case = fused_case(args.batch, args.duration, tol, solver, max_steps=2_000_000)
        return timed_solve(case, args.repeats)

    ref, _ = run(1e-9, False, True, 3)
    rows = []
    for tol in args.tolerances:
        walls = {}
        for name, (corrected, cut, iterations) in variants.items():
            sol, wall = run(tol, corrected, cut, iterations)
            steps = np.asarray(sol.num_steps)
            row = {
                "tol": tol,
                "variant": name,
                "low_rank_newton": corrected,
                "cut": cut,
                "newton_iterations": abs(iterations),
                "check_samples_at_switches": iterations < 0,
                "wall_s": wall,
                "mean_steps": float(steps.mean()),
                "max_steps": int(steps.max()),
                "mean_rejected": float(np.asarray(sol.num_rejected).mean()),
                "all_done": bool(np.all(np.asarray(sol.status) == batched.DONE)),
                "max_sample_error": float(np.nanmax(np.abs(np.asarray(sol.ys - ref.ys)))),
            }
            rows.append(row)
            walls[name] = wall
            print(
                f"tol {tol:g}, {name:>38}: {wall:.2f} s (x{walls['fixed'] / wall:.2f}), steps per lane mean "
                f"{row['mean_steps']:.0f} max {row['max_steps']}, rejected {row['mean_rejected']:.0f}, "
                f"max sample error {row['max_sample_error']:.1e}, all done {row['all_done']}",
                file=log,
                flush=True,
            )
    if args.json:
        print(json.dumps({"batch": args.batch, "duration_s": args.duration, "method": args.method, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
