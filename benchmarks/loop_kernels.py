"""The fused loop compiled as one kernel (``wecjax.batched.request_loop_kernels``) against the
thunk runtime's kernel-by-kernel dispatch.

XLA's CPU runtime runs a while loop's body as a sequence of small kernels (thunks), handed out
through its thread pool; the fused solver's step is a few hundred of them, each a few kB of
work. A loop with no scatter, sort or custom call whose body accesses fewer bytes than the
backend option ``xla_cpu_small_while_loop_byte_threshold`` (default 1024) is instead emitted
whole, as one function. ``FusedSolver.steps_per_write`` (32 in ``wecjax run``'s study; default 0)
puts the step attempts in such an inner loop, with one scatter of their samples after it, and
``request_loop_kernels()`` raises the threshold.

Each row is one fresh process running a fused Kvaerno4 solve of ``--batch`` lanes x
``--duration`` s (reference machine, Hs = 4.25 m, from rest, tol 1e-4;
``profile_fused.fused_case``), the fastest of ``--repeats`` after the compile, for:

* ``dispatch``: the old form (``steps_per_write=0``, a scatter after every attempt), default XLA;
* ``kernel``: ``steps_per_write=32`` and ``request_loop_kernels()`` before JAX starts;

each pinned to the first CPU before JAX starts (what ``throughput.py``'s pools and ``wecjax
run --workers`` do) and unpinned (a user's Python process). The figure compared is the wall
per lane-step (the step sequences differ by rounding, so the step counts differ slightly).

    python benchmarks/loop_kernels.py [--batch 8 32 64] [--duration 50] [--repeats 3] [--json]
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
import json, os, sys, time
form, pin, batch, duration, repeats = sys.argv[1], sys.argv[2] == "pinned", int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
if pin:
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
from wecjax import batched
if form == "kernel":
    batched.request_loop_kernels()
import jax
jax.config.update("jax_enable_x64", True)
from profile_fused import fused_case
solver = batched.FusedSolver(method="kvaerno4", steps_per_write=32 if form == "kernel" else 0)
case = fused_case(batch, duration, 1e-4, solver)
t0 = time.perf_counter()
compiled = case.solve.lower(case.u0, case.exc).compile()
compile_s = time.perf_counter() - t0
sol = jax.block_until_ready(compiled(case.u0, case.exc))
walls = []
for _ in range(repeats):
    t0 = time.perf_counter()
    sol = jax.block_until_ready(compiled(case.u0, case.exc))
    walls.append(time.perf_counter() - t0)
iterations = int(sol.num_steps.max())
print(json.dumps({"form": form, "pinned": pin, "batch": batch, "active": batched.loop_kernels_active(),
                  "hoisted_loops": compiled.as_text().count("xla_cpu_small_call"), "compile_s": compile_s,
                  "wall_s": min(walls), "loop_iterations": iterations, "status_done": int((sol.status == 1).sum()),
                  "us_per_lane_step": 1e6 * min(walls) / (iterations * batch)}))
"""


def run(form, pin, batch, duration, repeats):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # each child chooses its own
    return run_child(CHILD, [form, pin, batch, duration, repeats], env, what=f"{form}, {pin}, {batch} lanes")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, nargs="+", default=[8, 32, 64])
    p.add_argument("--duration", type=float, default=50.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if not hasattr(os, "sched_setaffinity"):
        sys.exit("needs os.sched_setaffinity (Linux)")
    log = sys.stderr if args.json else sys.stdout
    rows = []
    for batch in args.batch:
        for pin in ("pinned", "unpinned"):
            pair = {form: run(form, pin, batch, args.duration, args.repeats) for form in ("dispatch", "kernel")}
            ratio = pair["dispatch"]["us_per_lane_step"] / pair["kernel"]["us_per_lane_step"]
            for form, r in pair.items():
                print(
                    f"{batch:3d} lanes, {pin:8s}, {form:8s}: {r['wall_s']:.3f} s, {r['loop_iterations']} iterations, "
                    f"{r['us_per_lane_step']:.2f} us per lane-step, compile {r['compile_s']:.1f} s, "
                    f"loops hoisted {r['hoisted_loops']}",
                    file=log,
                    flush=True,
                )
            print(f"    kernel / dispatch: x{ratio:.2f} per lane-step", file=log, flush=True)
            rows.append({"batch": batch, "pin": pin, **pair, "speedup_per_lane_step": ratio})
    if args.json:
        print(json.dumps({"runs": rows, "duration_s": args.duration, "tolerance": 1e-4, "method": "kvaerno4", "nproc": os.cpu_count()}, indent=1))


if __name__ == "__main__":
    main()
