"""Step-size controller settings of the fused solver: steps, rejections, accuracy and wall.

One fused solve of ``--batch`` lanes x ``--duration`` s from rest (reference machine,
Hs = 4.25 m, ``--method``, valve-aware Newton iteration) for each controller variant and
tolerance. Reported: the wall (fastest of ``--repeats`` second calls), the mean and largest step
attempts per lane, the rejected share, and the largest sample difference from a solve at 1e-9
with the default settings (scaled states: MPa for the pressures). A variant is
``name:field=value,...`` with fields ``safety``, ``factor_min``, ``factor_max``,
``factor_min_accepted`` (FusedSolver) and ``pcoeff``, ``icoeff`` (integrate_batch).

    python benchmarks/controller.py [--batch 32] [--duration 100] [--tolerances 1e-4 1e-5] [--json] \\
        [--variants default: "shrink 0.5:factor_min_accepted=0.5" ...]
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

_CONTROLLER = ("pcoeff", "icoeff")


def parse_variant(text):
    name, _, spec = text.partition(":")
    fields = {}
    for item in filter(None, spec.split(",")):
        key, _, value = item.partition("=")
        fields[key.strip()] = float(value)
    return name, fields


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--duration", type=float, default=100.0)
    p.add_argument("--method", default="kvaerno4")
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-4, 1e-5])
    p.add_argument("--variants", nargs="+", default=["default:", "shrink 0.5:factor_min_accepted=0.5", "safety 0.8:safety=0.8", "I:pcoeff=0,icoeff=1"])
    p.add_argument("--repeats", type=int, default=3, help="timed calls per configuration; the fastest is reported")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout

    def run(tol, fields):
        solver = batched.FusedSolver(method=args.method, **{k: v for k, v in fields.items() if k not in _CONTROLLER})
        ctrl = {k: v for k, v in fields.items() if k in _CONTROLLER}
        return timed_solve(fused_case(args.batch, args.duration, tol, solver, max_steps=2_000_000, **ctrl), args.repeats)

    ref, _ = run(1e-9, {})
    rows = []
    for tol in args.tolerances:
        for name, fields in map(parse_variant, args.variants):
            sol, wall = run(tol, fields)
            steps = np.asarray(sol.num_steps)
            row = {
                "tol": tol,
                "variant": name,
                "fields": fields,
                "wall_s": wall,
                "mean_steps": float(steps.mean()),
                "max_steps": int(steps.max()),
                "rejected_share": float(np.asarray(sol.num_rejected).sum() / steps.sum()),
                "all_done": bool(np.all(np.asarray(sol.status) == batched.DONE)),
                "max_sample_error": float(np.nanmax(np.abs(np.asarray(sol.ys - ref.ys)))),
            }
            rows.append(row)
            print(
                f"tol {tol:g}, {name:>14}: {wall:.2f} s, steps per lane mean {row['mean_steps']:.0f} max {row['max_steps']}, "
                f"rejected {100 * row['rejected_share']:.1f} %, max sample error {row['max_sample_error']:.1e}, "
                f"all done {row['all_done']}",
                file=log,
                flush=True,
            )
    if args.json:
        print(json.dumps({"batch": args.batch, "duration_s": args.duration, "method": args.method, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
