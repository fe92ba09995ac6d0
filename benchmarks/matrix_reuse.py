"""Would reusing the Newton iteration matrix across steps pay? Two measurements that decide it.

CVODES and RADAU5 keep their iteration matrix M = (I - h gamma J)^-1 over several steps. In the
fused solver a step attempt forms M afresh for every lane (the block inverse and the Jacobian of
the step's start pass, about a quarter of a loop iteration). This script measures the two things
a reuse would depend on, on one group of ``--lanes`` lanes of the throughput case (Hs = 4.25 m,
Tp = 9.5 s), from the state at ``--t-mid`` s, with the loose settings at ``--tol`` but a fresh
matrix every attempt (as they were before they took ``FusedSolver.matrix_reuse_factor``):

1. **How much a matrix formed for another step size costs.** A reused M was formed with the
   h gamma of an earlier step. Here every step forms M from the Jacobian times a ``--factors``
   value f, that is with f h gamma in place of h gamma (exactly, since the Jacobian only builds
   M and its filter; the valve slopes of the low-rank hooks are scaled with it, so that the
   valve terms' per-iteration correction, which takes them out of M, matches the M it corrects,
   as it would have to with a reused M), and runs ``--n2`` loop iterations; printed: the
   simulated seconds per lane they reach, the rejected attempts, and the time per iteration
   against f = 1, as the median over ``--rounds`` rounds in rotating order (as
   ``iteration_cost.py`` does).
2. **How often all lanes of a group could skip the refresh.** The lanes step in lockstep, so a
   refresh skipped saves time only where every lane skips it. With the solver's own steps (the
   accepted steps of 100 s from ``--t-mid``, by ``trace_steps``), printed: the fraction of each
   lane's steps whose h is within [1, 1 + d) of the step before (a dead zone as RADAU5's, where
   h would be held and M kept; the steps at the step cap count among them), and that fraction
   to the power of the lanes, the share of loop iterations where all lanes would skip if the
   lanes were independent.

    python benchmarks/matrix_reuse.py [--factors 1 0.95 1.05 1.15] [--json]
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

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


sys.path.insert(0, str(Path(__file__).resolve().parent))
import _harness  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--factors", type=float, nargs="+", default=[1.0, 0.95, 1.05, 1.15])
    p.add_argument("--tol", type=float, default=2e-4)
    p.add_argument("--lanes", type=int, default=8)
    p.add_argument("--t-mid", type=float, default=100.0)
    p.add_argument("--n1", type=int, default=1024)
    p.add_argument("--n2", type=int, default=8192)
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--dead-zones", type=float, nargs="+", default=[0.1, 0.2])
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--valves-out", action="store_true", help="form M without the valves' slopes (J - a diag(kappa) b^T), each iteration adding them whole")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if not (args.factors and args.factors[0] == 1.0):
        sys.exit("the first factor must be 1 (the baseline)")
    log = sys.stderr if args.json else sys.stdout
    case = _harness.LoopCase(lanes=args.lanes, seed=args.seed, hs=4.25, tp=9.5, t_mid=args.t_mid, n2=args.n2, tol=args.tol)
    # Fresh matrices, as the loose settings formed them when this was measured (they keep them since).
    solver = _harness.make_solver("fused:matrix_reuse_factor=None", args.tol)

    def hooks(factor):
        h = case.hooks(solver)
        if args.valves_out:
            # M without the valves' slopes: J - a diag(kappa) b^T, and the correction's kappa0 = 0,
            # so that each iteration adds the valves' terms whole.
            jac, low_rank = h["jacobian"], h["low_rank_jacobian"]

            def rest(t, u, a):
                kappa, av, bv = low_rank(u, a)
                return factor * (jac(t, u, a) - jnp.einsum("ik,k,jk->ij", av, kappa, bv))

            h["jacobian"] = rest
            h["low_rank_jacobian"] = lambda u, a: (lambda k, av, bv: (0.0 * k, av, bv))(*low_rank(u, a))
        elif factor != 1.0:
            # J = (rest) + a diag(kappa) b^T: scaled as a whole, valve slopes included, so that the
            # valve terms' per-iteration correction is consistent with M, as with a reused M.
            jac, low_rank, switches = h["jacobian"], h["low_rank_jacobian"], h["low_rank_switches"]
            h["jacobian"] = lambda t, u, a: factor * jac(t, u, a)
            h["low_rank_jacobian"] = lambda u, a: (lambda k, av, bv: (factor * k, av, bv))(*low_rank(u, a))
            h["low_rank_switches"] = lambda u, a: (lambda k, sw: (factor * k, sw))(*switches(u, a))
        return h

    u_mid, h_mid = case.start(solver, hooks(1.0))
    out = {
        "tol": args.tol,
        "lanes": args.lanes,
        "t_mid_s": args.t_mid,
        "n1": args.n1,
        "n2": args.n2,
        "rounds": args.rounds,
        "cpu": _harness.cpu_model(),
        "mismatch": {},
        "dead_zone": {},
    }

    # 1. M formed with f h gamma.
    fns = {f: case.iterations(solver, hooks(f)) for f in args.factors}
    for f, fn in fns.items():
        jax.block_until_ready(fn(u_mid, h_mid, args.n1))
        out["mismatch"][f] = _harness.loop_progress(jax.block_until_ready(fn(u_mid, h_mid, args.n2)))
    for f, t in _harness.rotating_rounds(fns, u_mid, h_mid, args.n1, args.n2, args.rounds).items():
        out["mismatch"][f]["us_per_iteration"] = t
    names = list(fns)
    ref = np.asarray(out["mismatch"][1.0]["us_per_iteration"])
    base = out["mismatch"][1.0]["simulated_s_per_lane"]
    for f in names:
        rec = out["mismatch"][f]
        rec["median_time_ratio"] = float(np.median(np.asarray(rec["us_per_iteration"]) / ref))
        rec["progress_ratio"] = rec["simulated_s_per_lane"] / base
        print(
            f"M with {f:5.3f} h gamma: {rec['simulated_s_per_lane']:6.1f} simulated s per lane over {args.n2} iterations "
            f"({rec['progress_ratio']:.3f}x), {rec['mean_rejected_per_lane']:.0f} rejected, "
            f"{rec['median_time_ratio']:.3f}x the time per iteration",
            file=log,
        )

    # 2. The step-size ratios of the solver's own accepted steps.
    n_trace = int(round(100.0 / 0.01))
    sol = jax.jit(lambda u, hh: case.solve(solver, u, hh, args.t_mid, n_trace, 10**7, hooks(1.0), trace_steps=20000))(u_mid, h_mid)
    if not np.all(np.asarray(sol.status) == batched.DONE):
        sys.exit("the traced run did not finish")
    t = np.asarray(sol.step_t)
    ratios = []
    for b in range(args.lanes):
        tt = np.concatenate([[args.t_mid], t[b][np.isfinite(t[b])]])
        hh = np.diff(tt)
        ratios.append(hh[1:] / hh[:-1])
    for d in args.dead_zones:
        fr = [float(np.mean((r >= 1 - 1e-9) & (r < 1 + d))) for r in ratios]
        all_lanes = float(np.prod(fr))
        out["dead_zone"][d] = {"per_lane": fr, "all_lanes_if_independent": all_lanes}
        print(
            f"h within [1, {1 + d:.2f}) of the step before: {np.mean(fr):.3f} of a lane's steps (lanes {min(fr):.3f}-{max(fr):.3f}); "
            f"all {args.lanes} lanes at once: {all_lanes:.3f}",
            file=log,
        )
    if args.json:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
