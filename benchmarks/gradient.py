"""What a design gradient costs: value and gradient against the forward solve and central differences.

The question: how much dearer than evaluating the design objective is its gradient, in each
mode ``wecjax optimise`` offers, and how does that compare with central differences?

Each configuration runs in a fresh process: the objective J of wecjax.design.WearObjective
(soft counts, Hs = 4.25 m, 50 s chunks, rtol = atol = 1e-6, all 7 design parameters) for
``--realizations`` x D s (each of ``--durations``), evaluated (a) forward only and (b) with its
gradient (wecjax.design.value_and_grad), each jitted, called once to compile and then timed on
``--repeats`` more calls (the fastest is reported), for each of ``--solvers``:

* ``forward``: the fused solver as ``wecjax optimise --gradient forward`` builds it (Kvaerno3
  without the valve-aware Newton iteration, groups of 8 lanes), 7 tangents through the loop;
* ``reverse``: the same with its discrete adjoint (``--gradient reverse``, which ``--gradient
  auto`` picks from 5 free parameters on);
* ``diffrax``: the vmapped diffrax Kvaerno3 solves in reverse mode (slow; a cross-check).

Reported per configuration: the wall time of each, gradient / forward (same solver), gradient /
the fastest forward solve in the run, central finite differences over the 7 parameters (2 x 7
of the fastest forward solves) and over 8 / gradient, the gradient's difference from the other
solver's (max_k |g_k - h_k| / max_k |h_k|: the two modes' agreement), compile + first call, and
the peak resident set size of each process (it must not grow with D). Every child asks for the
loop kernels first, as ``wecjax optimise`` does (``--no-loop-kernels``: not).

    python benchmarks/gradient.py --json --durations 300 600 1500          # the headline
    python benchmarks/gradient.py --realizations 1 --durations 50 --solvers forward   # a quick look
"""

import argparse
import json
import os
import sys

import _harness as hz  # benchmarks/ is sys.path[0]; the children get it on PYTHONPATH (run_child)

CHILD = r"""
import json, resource, sys, time
import _harness as hz
if sys.argv[5] == "loop-kernels":
    hz.request_loop_kernels()  # as wecjax optimise does, before JAX starts
import jax
jax.config.update("jax_enable_x64", True)
import equinox as eqx
import wecjax
from wecjax import design as dz
n, duration, mode, solver_name = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4]
solver = hz.gradient_solver(solver_name)
base = wecjax.reference_config()
obj = hz.design_objective(base, duration)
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
                  "loop_kernels": hz.loop_kernels_active(),
                  "wall_s": second, "walls_s": walls, "objective": float(j), "failed": int(aux["failed"]), "gradient": grad,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true")
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--durations", type=float, nargs="+", default=[300.0, 600.0, 1500.0])
    p.add_argument("--solvers", nargs="+", choices=hz.GRADIENT_SOLVERS, default=["forward", "reverse"])
    p.add_argument("--repeats", type=int, default=3, help="timed calls after the compiling one; the fastest is reported (the machines are noisy)")
    p.add_argument("--no-loop-kernels", action="store_true", help="the children do not ask for XLA's whole-loop kernels first")
    hz.add_record_option(p, "gradient")
    args = p.parse_args()
    args.loop_kernels = not args.no_loop_kernels
    log = sys.stderr if args.json else sys.stdout
    rows = []
    for duration in args.durations:
        runs = {}
        for solver in args.solvers:
            for mode in ("forward", "gradient"):
                runs[solver, mode] = hz.run_child(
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
                row["difference_to_" + others[0]] = hz.gradient_difference(g, h)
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
    record = {"runs": rows, "loop_kernels": args.loop_kernels, "cpu_model": hz.cpu_model(), "nproc": os.cpu_count()}
    if args.record is not None:
        print(f"record: {hz.write_record('gradient', record, args.record)}", file=log)
    if args.json:
        print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
