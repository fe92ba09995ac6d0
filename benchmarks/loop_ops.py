"""The fused loop's compiled body: its XLA instructions by kind, and its time per iteration.

On XLA:CPU each instruction of the while body (a loop fusion, a dot, a scatter) is one kernel
launch per iteration, and at 8-64 lanes the launches, not the arithmetic, set much of the cost
(``profile_fused.py``). This script compiles one fused solve as ``wecjax run`` integrates the
compressible model (Kvaerno4 with the valve-aware Newton iteration, or ``--method``), counts
the instructions of the while body by opcode (fusions by kind), and times a second call.
Compare two commits by running it at each, alternating, several times (the machine is shared):

    python benchmarks/loop_ops.py [--batch 32] [--duration 200] [--method kvaerno4] [--json]

Measured this way (2026-12-13, 32 lanes x 200 s, 3 alternating pairs): the radiation terms
C z and A z as element-wise sums instead of matmuls took the body from 408 to 374 instructions
(50 to 37 dots) and the solve from 2.47-2.83 s to 2.11-2.41 s. That change was reverted the
same day, because its rounding-level differences moved a fragile gradient check in
tests/test_simulate.py (the bulk-modulus one) past its bound, and re-applied once that check
ran at rtol 1e-9 (benchmarks/README.md).
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from wecjax import batched  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from profile_fused import fused_case, timed_solve  # noqa: E402  (the same case as the step profile)


def while_body_ops(hlo_text: str) -> collections.Counter:
    """Instruction counts of the (first) while loop body in an optimised HLO module's text."""
    body = re.search(r"body=(%[\w.\-]+)", hlo_text).group(1)
    lines, inside = [], False
    for line in hlo_text.splitlines():
        if line.startswith(body + " ") and line.rstrip().endswith("{"):
            inside = True
        elif inside and line.strip() == "}":
            break
        elif inside:
            lines.append(line)
    ops = collections.Counter()
    for line in lines:
        m = re.search(r"= \S+ (\w[\w-]*)\(", line)
        if m:
            op = m.group(1)
            if op == "fusion":
                kind = re.search(r"kind=(\w+)", line)
                op = "fusion:" + (kind.group(1) if kind else "?")
            ops[op] += 1
    return ops


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--duration", type=float, default=200.0)
    p.add_argument("--tol", type=float, default=1e-4)
    p.add_argument("--method", default="kvaerno4")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    B, T = args.batch, args.duration
    case = fused_case(B, T, args.tol, batched.FusedSolver(method=args.method))
    ops = while_body_ops(case.solve.lower(case.u0, case.exc).compile().as_text())
    sol, wall = timed_solve(case)
    iters = int(jnp.max(sol.num_steps))
    log = sys.stderr if args.json else sys.stdout
    print(f"while body: {sum(ops.values())} instructions, {dict(ops.most_common())}", file=log)
    print(
        f"{B} lanes x {T:g} s at {args.tol:g}: {wall:.2f} s, {iters} iterations, {wall / iters * 1e6:.0f} us per iteration, "
        f"{wall / iters / B * 1e6:.2f} us per lane-step",
        file=log,
    )
    if args.json:
        print(
            json.dumps(
                {
                    "batch": B,
                    "duration_s": T,
                    "tol": args.tol,
                    "method": args.method,
                    "body_ops": dict(ops),
                    "wall_s": wall,
                    "iterations": iters,
                    "us_per_iteration": wall / iters * 1e6,
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
