"""Cost of the gradient of the ensemble wear objective, against the forward solve and finite differences.

Each configuration runs in a fresh subprocess: the objective J of wecjax.design.WearObjective
(soft counts, Hs = 4.25 m, 50 s chunks, all 7 design parameters) for n realizations x D s,
evaluated (a) forward only and (b) with its reverse-mode gradient (eqx.filter_value_and_grad),
each jitted, called once to compile and then timed on a second call. Reported per
configuration: the wall time of each, the ratio gradient / forward, the ratio of central finite
differences over the 7 parameters (2 x 7 forward solves) to the gradient, and the peak
resident set size of each process (memory must not grow with D: the chunk scan's body is
rematerialised, see wecjax.design).

    python benchmarks/gradient.py [--json] [--realizations 4] [--durations 300 1500]
"""

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import equinox as eqx
import wecjax
from wecjax import design as dz, montecarlo as mc
n, duration, mode = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
base = wecjax.reference_config()
settings = mc.StreamSettings(duration=duration, t_start=duration / 3, chunk=50.0, soft_width=0.02)
obj = dz.WearObjective(sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=mc.default_levels(base, 0.05),
                       settings=settings, power_target=1.4e5, power_scale=3e3, bore_ref=1.2e-14, ring_ref=9e-12)
keys = jax.random.split(jax.random.PRNGKey(0), n)
d = dz.Design.of(base)
f = lambda d: dz.evaluate(d, keys, obj, base)
fn = eqx.filter_jit(f) if mode == "forward" else eqx.filter_jit(eqx.filter_value_and_grad(f, has_aux=True))
t = time.perf_counter(); out = jax.block_until_ready(fn(d)); first = time.perf_counter() - t
t = time.perf_counter(); out = jax.block_until_ready(fn(d)); second = time.perf_counter() - t
j, aux = out if mode == "forward" else out[0]
print(json.dumps({"realizations": n, "duration_s": duration, "mode": mode, "first_call_s": first, "wall_s": second,
                  "objective": float(j), "failed": int(aux["failed"]),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--json", action="store_true")
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--durations", type=float, nargs="+", default=[300.0, 1500.0])
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    rows = []
    for duration in args.durations:
        pair = {}
        for mode in ("forward", "gradient"):
            out = subprocess.run([sys.executable, "-c", CHILD, str(args.realizations), str(duration), mode],
                                 capture_output=True, text=True)
            if out.returncode:
                sys.exit(f"child failed ({mode}, {duration} s):\n{out.stderr[-3000:]}")
            pair[mode] = json.loads(out.stdout.strip().splitlines()[-1])
        fwd, grad = pair["forward"], pair["gradient"]
        row = {"realizations": args.realizations, "duration_s": duration, "forward": fwd, "gradient": grad,
               "gradient_over_forward": grad["wall_s"] / fwd["wall_s"],
               "central_fd_over_gradient": 14 * fwd["wall_s"] / grad["wall_s"]}
        rows.append(row)
        print(f"{args.realizations} x {duration:.0f} s: forward {fwd['wall_s']:.1f} s ({fwd['peak_rss_mb']:.0f} MB), "
              f"value+gradient {grad['wall_s']:.1f} s ({grad['peak_rss_mb']:.0f} MB); gradient / forward "
              f"{row['gradient_over_forward']:.2f}x; central differences over 7 parameters would cost "
              f"{row['central_fd_over_gradient']:.1f}x the gradient; compile+first call {fwd['first_call_s']:.0f} s / "
              f"{grad['first_call_s']:.0f} s; failed {fwd['failed']}/{grad['failed']}", file=log, flush=True)
    if args.json:
        print(json.dumps({"runs": rows}, indent=1))


if __name__ == "__main__":
    main()
