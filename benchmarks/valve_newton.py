"""The fused solver with and without its valve-aware Newton iteration (FusedSolver.low_rank_newton).

One fused solve of ``--batch`` lanes x ``--duration`` s from rest (reference machine,
Hs = 4.25 m), at each tolerance, with the Newton matrix (a) fixed at the step's start, as before,
and (b) corrected at every iteration for the check valves' slopes at the iterate
(``Compressible.low_rank_jacobian``, Sherman-Morrison). Reported for each: the wall time (second
call), the mean and largest step attempts per lane (the largest sets a lockstep batch's
iterations), rejections, and the largest sample difference from a solve at 1e-9 without the
correction (scaled states: MPa for pressures). The wall is the fastest of ``--repeats`` calls
(the machine is shared and single 2 s timings vary by 30 %).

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
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout

    def run(tol, corrected):
        case = fused_case(args.batch, args.duration, tol, batched.FusedSolver(low_rank_newton=corrected), max_steps=2_000_000)
        return timed_solve(case, args.repeats)

    ref, _ = run(1e-9, False)
    rows = []
    for tol in args.tolerances:
        pair = {}
        for corrected in (False, True):
            sol, wall = run(tol, corrected)
            steps = np.asarray(sol.num_steps)
            pair[corrected] = row = {
                "tol": tol, "low_rank_newton": corrected, "wall_s": wall, "mean_steps": float(steps.mean()),
                "max_steps": int(steps.max()), "mean_rejected": float(np.asarray(sol.num_rejected).mean()),
                "all_done": bool(np.all(np.asarray(sol.status) == batched.DONE)),
                "max_sample_error": float(np.nanmax(np.abs(np.asarray(sol.ys - ref.ys))))}
            rows.append(row)
            print(f"tol {tol:g}, valve-aware Newton {'on ' if corrected else 'off'}: {wall:.2f} s, steps per lane mean "
                  f"{row['mean_steps']:.0f} max {row['max_steps']}, rejected {row['mean_rejected']:.0f}, "
                  f"max sample error {row['max_sample_error']:.1e}, all done {row['all_done']}", file=log, flush=True)
        print(f"  speed-up {pair[False]['wall_s'] / pair[True]['wall_s']:.2f}x, steps of the slowest lane "
              f"{pair[True]['max_steps'] / pair[False]['max_steps']:.2f}x", file=log, flush=True)
    if args.json:
        print(json.dumps({"batch": args.batch, "duration_s": args.duration, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
