"""Gradient accuracy against cost: forward mode through the fused solver against central differences.

``gradient.py`` compares costs at one tolerance. A finite-difference gradient of an adaptive
solve is only as good as the solve allows: the step sequence changes with the parameter, so the
difference quotient carries noise of order (solution error) / delta on top of its delta**2
truncation error. This script measures the error of each way of getting the gradient of the
objective of ``gradient.py`` (J of wecjax.design.WearObjective, soft counts, Hs = 4.25 m, 50 s
chunks, all 7 design parameters, n realizations x D s, fused solver), and its cost:

* the **reference**: forward mode (``design.value_and_grad(..., solver=FusedSolver())``) at
  rtol = atol = ``--reference-tol`` (default 1e-9); its own error is bounded by its difference to
  the same at 10x the tolerance, which is reported;
* **forward mode** at each of ``--tolerances``: wall time of value + gradient (second call);
* **central differences** at each of ``--tolerances`` and each step ``--deltas`` (in the design
  coordinates u, which are logits of the log-scaled parameters, O(1)): 2 x 7 forward solves,
  timed one by one after one compile call.

The error of a gradient g is max_k |g_k - ref_k| / max_k |ref_k| (componentwise relative errors
blow up on components near zero). Printed: each method's error and wall time, and, for the
forward-mode gradient at each tolerance, the most accurate central differences at the same
tolerance with their cost ratio (``gradient.py``'s figure), and the cheapest central differences,
at any tolerance and step tried, at least as accurate, with their cost ratio.

    python benchmarks/gradient_accuracy.py [--json] [--realizations 4] [--duration 300]
        [--tolerances 1e-6 1e-7 1e-8] [--deltas 1e-2 1e-3 1e-4] [--reference-tol 1e-9]
"""

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402

import wecjax  # noqa: E402
from wecjax import design as dz  # noqa: E402
from wecjax.batched import FusedSolver  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _harness import design_objective, gradient_difference  # noqa: E402


def _timed(fn, *args):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t


def summarise(rows):
    """For the forward-mode gradient at each tolerance: the most accurate central differences at
    the same tolerance, and the cheapest at any tolerance and step tried that are at least as
    accurate, with cost ratios (and a printable line under "line")."""
    out = []
    for row in rows:
        fm = row["forward_mode"]
        same = min(row["central_differences"], key=lambda fd: fd["error"])
        entry = {
            "tol": fm["tol"],
            "error": fm["error"],
            "wall_s": fm["wall_s"],
            "same_tol_best_fd": {"delta": same["delta"], "error": same["error"], "wall_s": same["wall_s"]},
            "central_fd_over_gradient_same_tol": same["wall_s"] / fm["wall_s"],
        }
        line = (
            f"forward mode at {fm['tol']:g}: error {fm['error']:.1e} in {fm['wall_s']:.2f} s. At the same tolerance the "
            f"most accurate central differences (delta {same['delta']:g}) have error {same['error']:.1e} and cost "
            f"{entry['central_fd_over_gradient_same_tol']:.1f}x the gradient. "
        )
        matched = [(fd, r["tol"]) for r in rows for fd in r["central_differences"] if fd["error"] <= fm["error"]]
        if matched:
            fd, tol = min(matched, key=lambda m: m[0]["wall_s"])
            entry["matched_fd"] = {"tol": tol, "delta": fd["delta"], "error": fd["error"], "wall_s": fd["wall_s"]}
            entry["central_fd_over_gradient_matched"] = fd["wall_s"] / fm["wall_s"]
            line += (
                f"The cheapest at least as accurate: tol {tol:g}, delta {fd['delta']:g}, error {fd['error']:.1e}, "
                f"{fd['wall_s']:.1f} s = {entry['central_fd_over_gradient_matched']:.1f}x the gradient."
            )
        else:
            entry["matched_fd"] = entry["central_fd_over_gradient_matched"] = None
            line += "No central-difference gradient tried is as accurate."
        entry["line"] = line
        out.append(entry)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true")
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-6, 1e-7, 1e-8])
    p.add_argument("--deltas", type=float, nargs="+", default=[1e-2, 1e-3, 1e-4])
    p.add_argument("--reference-tol", type=float, default=1e-9)
    args = p.parse_args()
    if any(t <= 0 for t in args.tolerances + [args.reference_tol]) or any(d <= 0 for d in args.deltas):
        sys.exit("tolerances and deltas must be positive")
    log = sys.stderr if args.json else sys.stdout
    base = wecjax.reference_config()
    keys = jax.random.split(jax.random.PRNGKey(0), args.realizations)
    d0 = dz.Design.of(base)
    names = list(d0.u)
    solver = FusedSolver()

    def gradient(tol):
        obj = design_objective(base, args.duration, tol)
        fn = eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, base, solver=solver))
        (_, first) = _timed(fn, d0)
        ((j, aux), g), wall = _timed(fn, d0)
        return {
            "tol": tol,
            "objective": float(j),
            "failed": int(aux["failed"]),
            "wall_s": wall,
            "first_call_s": first,
            "gradient": {k: float(v) for k, v in g.u.items()},
        }

    ref = gradient(args.reference_tol)
    print(f"reference: forward mode at {args.reference_tol:g}, J = {ref['objective']:.8f}, {ref['wall_s']:.1f} s", file=log, flush=True)
    check = gradient(10 * args.reference_tol)
    ref_error = gradient_difference(check["gradient"], ref["gradient"])
    print(f"  at {10 * args.reference_tol:g} it differs by {ref_error:.1e} (a bound on the reference's own error)", file=log, flush=True)

    rows = []
    for tol in args.tolerances:
        fm = gradient(tol)
        fm["error"] = gradient_difference(fm["gradient"], ref["gradient"])
        print(
            f"tol {tol:g}: forward mode error {fm['error']:.1e}, value + gradient {fm['wall_s']:.2f} s (compile + first call {fm['first_call_s']:.0f} s)",
            file=log,
            flush=True,
        )
        obj = design_objective(base, args.duration, tol)
        fwd = eqx.filter_jit(lambda d, obj=obj: dz.evaluate(d, keys, obj, base, solver=solver)[0])
        _, first = _timed(fwd, d0)
        (j0, wall0) = _timed(fwd, d0)
        fds = []
        for delta in args.deltas:
            g, walls = {}, []
            for k in names:
                vals = []
                for sign in (1.0, -1.0):
                    u = dict(d0.u)
                    u[k] = u[k] + sign * delta
                    jv, w = _timed(fwd, dz.Design(u=u, keep=d0.keep))
                    vals.append(float(jv))
                    walls.append(w)
                g[k] = (vals[0] - vals[1]) / (2 * delta)
            fd = {"delta": delta, "gradient": g, "wall_s": sum(walls), "error": gradient_difference(g, ref["gradient"])}
            fds.append(fd)
            print(f"  central differences, delta {delta:g}: error {fd['error']:.1e}, {fd['wall_s']:.2f} s ({len(walls)} forward solves)", file=log, flush=True)
        rows.append(
            {"tol": tol, "forward_mode": fm, "forward_wall_s": wall0, "forward_first_call_s": first, "objective": float(j0), "central_differences": fds}
        )

    summary = {"reference_tol": args.reference_tol, "reference_error_bound": ref_error, "forward_mode": summarise(rows)}
    print(file=log)
    for entry in summary["forward_mode"]:
        print(entry.pop("line"), file=log)
    if args.json:
        print(
            json.dumps(
                {
                    "realizations": args.realizations,
                    "duration_s": args.duration,
                    "parameters": names,
                    "reference": ref,
                    "reference_check": check,
                    "rows": rows,
                    "summary": summary,
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
