"""Cost of the gradient of the ensemble wear objective, against the forward solve and finite differences.

Each configuration runs in a fresh subprocess: the objective J of wecjax.design.WearObjective
(soft counts, Hs = 4.25 m, 50 s chunks, rtol = atol = 1e-6, all 7 design parameters) for n
realizations x D s, evaluated (a) forward only and (b) with its gradient
(wecjax.design.value_and_grad), each jitted, called once to compile and then timed on
``--repeats`` more calls (the fastest is reported; until 2026-12-22 one call), for each solver
of ``--solvers``:

* ``diffrax``: vmapped diffrax Kvaerno3 solves, gradient by reverse mode;
* ``fused``: the fused ensemble solver (wecjax.batched), gradient by forward mode (jacfwd, 7
  tangents through the same loop);
* ``fused-plain``: the same without the valve-aware Newton iteration
  (``FusedSolver(low_rank_newton=False)``), as ``wecjax optimise`` uses it;
  ``fused-kvaerno4-plain``: the same with Kvaerno4 (which ``wecjax run`` uses);
  ``fused-plain-kernel``: ``fused-plain`` with the inner loops and lane groups that loop
  kernels compile whole (``steps_per_write=32, max_lanes=8``; run it with ``--loop-kernels``):
  the fastest forward solve of the optimiser's objective; ``fused-kernel``: the same with the
  valve-aware iteration, its step cuts at the valves' kinks and up to 5 Newton iterations;
  ``fused-plain-reverse``: ``fused-plain-kernel`` in reverse mode (``differentiation="reverse"``,
  the fused solver's discrete adjoint; ``wecjax optimise --gradient reverse``).

Reported per configuration and solver: the wall time of each, gradient / forward (same
solver), gradient / the fastest forward solve in the run, central finite differences over the
7 parameters (2 x 7 of the fastest forward solves) / gradient and over 8 (2 x 8, the count issue
5's target names), the gradient's agreement with
the other solver's, and the peak resident set size of each process (memory must not grow with
D).

With ``--loop-kernels`` every child first calls ``wecjax.batched.request_loop_kernels()``, as
``wecjax run`` does (``loop_kernels.py``; ``wecjax optimise`` does not, see there).

    python benchmarks/gradient.py [--json] [--realizations 4] [--durations 300 1500] [--solvers diffrax fused] [--repeats 3] [--loop-kernels]
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _harness import gradient_difference, run_child  # noqa: E402

CHILD = r"""
import json, resource, sys, time
from wecjax import batched
if sys.argv[5] == "loop-kernels":
    batched.request_loop_kernels()  # as wecjax run does, before JAX starts
import jax
jax.config.update("jax_enable_x64", True)
import equinox as eqx
import wecjax
from wecjax import design as dz
n, duration, mode, solver_name = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4]
from _harness import design_objective, gradient_solver
solver = gradient_solver(solver_name)
base = wecjax.reference_config()
obj = design_objective(base, duration)
keys = jax.random.split(jax.random.PRNGKey(0), n)
d = dz.Design.of(base)
if mode == "forward":
    fn = eqx.filter_jit(lambda d: dz.evaluate(d, keys, obj, base, solver=solver))
else:
    fn = eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, base, solver=solver))
t = time.perf_counter(); out = jax.block_until_ready(fn(d)); first = time.perf_counter() - t
walls = []
for _ in range(int(sys.argv[6])):
    t = time.perf_counter(); out = jax.block_until_ready(fn(d)); walls.append(time.perf_counter() - t)
second = min(walls)
j, aux = out if mode == "forward" else out[0]
grad = {} if mode == "forward" else {k: float(v) for k, v in out[1].u.items()}
print(json.dumps({"realizations": n, "duration_s": duration, "mode": mode, "solver": solver_name, "first_call_s": first,
                  "loop_kernels": batched.loop_kernels_active(),
                  "wall_s": second, "walls_s": walls, "objective": float(j), "failed": int(aux["failed"]), "gradient": grad,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true")
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--durations", type=float, nargs="+", default=[300.0, 1500.0])
    p.add_argument(
        "--solvers",
        nargs="+",
        choices=("diffrax", "fused", "fused-plain", "fused-kvaerno4-plain", "fused-plain-kernel", "fused-kernel", "fused-plain-reverse"),
        default=["diffrax", "fused"],
    )
    p.add_argument("--repeats", type=int, default=3, help="timed calls after the compiling one; the fastest is reported (the machines are noisy)")
    p.add_argument("--loop-kernels", action="store_true", help="each child calls wecjax.batched.request_loop_kernels() first, as wecjax run does")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    rows = []
    for duration in args.durations:
        runs = {}
        for solver in args.solvers:
            for mode in ("forward", "gradient"):
                runs[solver, mode] = run_child(
                    CHILD,
                    [args.realizations, duration, mode, solver, "loop-kernels" if args.loop_kernels else "default", args.repeats],
                    what=f"{solver} {mode}, {duration} s",
                )
        fastest = min(runs[s, "forward"]["wall_s"] for s in args.solvers)
        for solver in args.solvers:
            fwd, grad = runs[solver, "forward"], runs[solver, "gradient"]
            row = {
                "realizations": args.realizations,
                "duration_s": duration,
                "solver": solver,
                "forward": fwd,
                "gradient": grad,
                "gradient_over_forward": grad["wall_s"] / fwd["wall_s"],
                "gradient_over_fastest_forward": grad["wall_s"] / fastest,
                "central_fd_over_gradient": 14 * fastest / grad["wall_s"],
                # issue 5's target is stated for 8 parameters (16 solves); the design has 7
                "central_fd_8_over_gradient": 16 * fastest / grad["wall_s"],
            }
            others = [s for s in args.solvers if s != solver]
            if others:
                g, h = grad["gradient"], runs[others[0], "gradient"]["gradient"]
                row["difference_to_" + others[0]] = gradient_difference(g, h)
            rows.append(row)
            print(
                f"{args.realizations} x {duration:.0f} s, {solver}: forward {fwd['wall_s']:.1f} s ({fwd['peak_rss_mb']:.0f} MB), "
                f"value+gradient {grad['wall_s']:.1f} s ({grad['peak_rss_mb']:.0f} MB); gradient / forward "
                f"{row['gradient_over_forward']:.2f}x, / fastest forward {row['gradient_over_fastest_forward']:.2f}x; "
                f"central differences over the 7 parameters (fastest forward) would cost "
                f"{row['central_fd_over_gradient']:.1f}x the gradient, over 8 (the issue's) "
                f"{row['central_fd_8_over_gradient']:.1f}x; compile+first call {fwd['first_call_s']:.0f} s / "
                f"{grad['first_call_s']:.0f} s; failed {fwd['failed']}/{grad['failed']}"
                + (f"; gradient differs from {others[0]}'s by {row['difference_to_' + others[0]]:.1e} of its largest component" if others else ""),
                file=log,
                flush=True,
            )
    if args.json:
        print(json.dumps({"runs": rows, "loop_kernels": args.loop_kernels}, indent=1))


if __name__ == "__main__":
    main()
