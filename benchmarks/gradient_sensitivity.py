"""How the fused solver's forward-mode tangents take the implicit stages: accuracy and cost.

The design gradient of ``gradient.py`` (J of wecjax.design.WearObjective, soft counts, Hs =
4.25 m, 50 s chunks, all 7 design parameters, n realizations x D s) by forward mode through the
fused solver as ``wecjax optimise`` runs it (Kvaerno3 without the valve-aware iteration,
``steps_per_write=32, max_lanes=8``, loop kernels requested), for each ``--variants`` entry:

* an integer T: ``FusedSolver(sensitivity_iterations=T)``, each stage's tangent from T
  iterations of the stage equation linearised at the converged stage (the staggered corrector);
* ``through``: the tangents taken through the Newton iterations themselves (the method before
  2026-12-18; ``sensitivity_iterations=None`` existed only at the commit that added this
  script, and was removed in the next, so this variant runs only there).

Error = max_k |g_k - ref_k| / max_k |ref_k| against a reference gradient: by default the 1e-9
forward-mode gradient of ``gradient_accuracy_2026-12-13.json`` (same objective; its own error
is about 8e-6, its difference to the same at 1e-8; the code has changed since only by rounding),
or ``--reference FILE`` of that script's JSON form. Each (variant, tolerance) runs in a fresh
process; the wall is the faster of two calls after the compiling one, and the forward solve of
the same objective is timed the same way at each tolerance for the ratio.

    python benchmarks/gradient_sensitivity.py [--json] [--realizations 4] [--duration 300]
        [--tolerances 1e-6 1e-7] [--variants 2 3]
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _harness import cpu_model, gradient_difference, run_child  # noqa: E402

HERE = Path(__file__).resolve().parent

CHILD = r"""
import json, sys, time
from wecjax import batched
batched.request_loop_kernels()
import jax
jax.config.update("jax_enable_x64", True)
import equinox as eqx
import wecjax
from wecjax import design as dz
n, duration, tol, variant = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
kw = dict(low_rank_newton=False, steps_per_write=32, max_lanes=8)
if variant == "through":
    kw["sensitivity_iterations"] = None
elif variant != "forward":
    kw["sensitivity_iterations"] = int(variant)
solver = batched.FusedSolver(**kw)
from _harness import design_objective
base = wecjax.reference_config()
obj = design_objective(base, duration, tol)
keys = jax.random.split(jax.random.PRNGKey(0), n)
d = dz.Design.of(base)
if variant == "forward":
    fn = eqx.filter_jit(lambda d: dz.evaluate(d, keys, obj, base, solver=solver))
else:
    fn = eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, base, solver=solver))
t = time.perf_counter(); out = jax.block_until_ready(fn(d)); first = time.perf_counter() - t
walls = []
for _ in range(2):
    t = time.perf_counter(); out = jax.block_until_ready(fn(d)); walls.append(time.perf_counter() - t)
j, aux = out if variant == "forward" else out[0]
grad = {} if variant == "forward" else {k: float(v) for k, v in out[1].u.items()}
print(json.dumps({"variant": variant, "tol": tol, "first_call_s": first, "walls_s": walls, "wall_s": min(walls),
                  "objective": float(j), "failed": int(aux["failed"]), "gradient": grad}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true")
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-6, 1e-7])
    p.add_argument("--variants", nargs="+", default=["2", "3"])
    p.add_argument(
        "--reference",
        type=Path,
        default=HERE / "records" / "gradient_accuracy_2026-12-13.json",
        help="a gradient_accuracy.py JSON record whose 'reference' gradient is for the same realizations and duration",
    )
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    ref_record = json.loads(args.reference.read_text())
    if (ref_record["realizations"], ref_record["duration_s"]) != (args.realizations, args.duration):
        sys.exit(
            f"the reference is for {ref_record['realizations']} x {ref_record['duration_s']} s, not "
            f"{args.realizations} x {args.duration} s: rebuild one with gradient_accuracy.py"
        )
    ref = ref_record["reference"]["gradient"]
    rows = []
    for tol in args.tolerances:
        fwd = run_child(CHILD, [args.realizations, args.duration, tol, "forward"], what=f"forward, {tol:g}")
        print(f"tol {tol:g}: forward solve {fwd['wall_s']:.2f} s", file=log, flush=True)
        for variant in args.variants:
            r = run_child(CHILD, [args.realizations, args.duration, tol, variant], what=f"{variant}, {tol:g}")
            r["error"] = gradient_difference(r["gradient"], ref)
            r["gradient_over_forward"] = r["wall_s"] / fwd["wall_s"]
            r["forward_wall_s"] = fwd["wall_s"]
            rows.append(r)
            print(
                f"tol {tol:g}, {variant}: value+gradient {r['wall_s']:.2f} s ({r['gradient_over_forward']:.2f}x the forward "
                f"solve), error {r['error']:.2e} of the largest component, failed {r['failed']}",
                file=log,
                flush=True,
            )
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    if args.json:
        print(
            json.dumps(
                {
                    "realizations": args.realizations,
                    "duration_s": args.duration,
                    "commit": commit,
                    "cpu": cpu_model(),
                    "reference": str(args.reference.name),
                    "rows": rows,
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
