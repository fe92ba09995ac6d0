"""Work-precision: the wear-profile error against wall time, for each solver setting at each tolerance.

The question: which setting gives a wanted accuracy cheapest, and is ``wecjax run``'s solver on
the front? The case and the errors are those of ``throughput.py`` (``_harness.py``): reference
machine, Hs = 4.25 m, ``--realizations`` x ``--duration`` s, against a tight reference on the
same keys (diffrax's Kvaerno3 at 1e-9 by default, the pathwise reference ``throughput.py``
shares through ``--reference-cache``). Each of ``--solvers`` (names of ``_harness.make_solver``)
runs at each of ``--tolerances`` in this process: its wall time (the fastest of ``--repeats``
calls after compiling), step count and both errors, the pathwise (the worst realization) and
the statistical (the ensemble means), are one point. ``--foreign throughput.json`` adds the
scipy and CVODES points of a ``throughput.py --json`` run of the same case.

Writes the plot (two panels, one per error) to ``--out`` (default: next to the record, or
results/work_precision.png), and with ``--json`` prints the points. The loop kernels are asked
for first, as ``wecjax run`` does (``--no-loop-kernels``: not).

    python benchmarks/work_precision.py --json --record      # the headline: 4 x 1500 s
    python benchmarks/work_precision.py --realizations 2 --duration 50 --t-start 10 --solvers fused --tolerances 1e-3 \\
        --reference-solver fused --reference-tol 1e-3 --out /tmp   # a quick look
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import _harness as hz  # benchmarks/ is sys.path[0]

SOLVERS = ["fused", "fused-loose", "fused-tight", "Kvaerno3"]  # wecjax run's; its two sides at every tolerance; vmapped diffrax
TOLERANCES = [1e-3, 2e-4, 1e-4, 5e-5, 2e-5, 1e-5, 1e-6, 1e-7]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--t-start", type=float, default=500.0)
    p.add_argument("--tolerances", type=float, nargs="+", default=TOLERANCES)
    p.add_argument("--solvers", nargs="+", default=SOLVERS, help="names of _harness.make_solver, e.g. fused-tight:newton.iterations=4")
    p.add_argument("--foreign", help="a throughput.py --json record of the same case to overlay")
    p.add_argument("--reference-solver", default="Kvaerno3")
    p.add_argument("--reference-tol", type=float, default=1e-9)
    p.add_argument("--reference-cache", default="results/benchmarks/reference.npz", help="shared with throughput.py --criterion pathwise")
    p.add_argument("--out", help="folder of the plot (default: the record's, or results/)")
    p.add_argument("--no-loop-kernels", action="store_true", help="do not ask for XLA's whole-loop kernels")
    p.add_argument("--repeats", type=int, default=1, help="timed calls per point after the first; the fastest is kept")
    p.add_argument("--json", action="store_true")
    hz.add_record_option(p, "work_precision")
    args = p.parse_args()
    if not args.no_loop_kernels and not hz.request_loop_kernels():
        sys.exit("request_loop_kernels needs a process whose JAX backend has not started")
    import jax

    jax.config.update("jax_enable_x64", True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import wecjax
    from wecjax import montecarlo as mc

    log = sys.stderr if args.json else sys.stdout
    params = wecjax.reference_config()
    sea = wecjax.SeaState(4.25, 9.5)
    levels = mc.default_levels(params, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(0), args.realizations)  # throughput.py's check realizations
    T, t0 = args.duration, args.t_start
    ref = hz.reference(params, sea, keys, levels, T, t0, cache=args.reference_cache, solver=args.reference_solver, tol=args.reference_tol)
    print(
        f"reference: {args.reference_solver} at {args.reference_tol:g}{' (cached)' if ref['cached'] else ''}, {ref['wall_s']:.0f} s, "
        f"{ref['steps']:.0f} steps per realization",
        file=log,
        flush=True,
    )
    points = []
    for name in args.solvers:
        for tol in args.tolerances:
            r = hz.wecjax_wear(params, sea, keys, levels, T, t0, rtol=tol, atol=tol, solver=name, repeats=args.repeats)
            per = hz.realization_errors(r["bore"], r["ring"], ref)
            row = {
                "method": f"wecjax {name}",
                "tol": tol,
                "error": max(per) if r["ok"] else float("inf"),
                "error_statistical": hz.ensemble_error(r["bore"], r["ring"], ref) if r["ok"] else float("inf"),
                "per_realization_error": per,
                "wall_s": r["wall_s"],
                "throughput": args.realizations * T / r["wall_s"],
                "steps": r["steps"],
                "failed": r["failed"],
            }
            points.append(row)
            print(
                f"{row['method']:30s} tol {tol:6.0e}: error {row['error']:.2e} pathwise, {row['error_statistical']:.2e} statistical, "
                f"{row['throughput']:7.1f} realization-s per wall-s, {r['steps']:.0f} steps, failed {r['failed']}",
                file=log,
                flush=True,
            )
    if args.foreign:
        rec = json.loads(Path(args.foreign).read_text())
        for row in rec["ladder"]:
            if not row["method"].startswith("wecjax"):
                points.append({**row, "error": row.get("error_pathwise", row["error"]), "method": f"{row['method']} ({rec['processes']} processes)"})
    record = {
        "points": points,
        "realizations": args.realizations,
        "duration_s": T,
        "t_start_s": t0,
        "reference": {"solver": args.reference_solver, "tol": args.reference_tol},
        "loop_kernels": hz.loop_kernels_active(),
        "repeats": args.repeats,
        "cpu_model": hz.cpu_model(),
    }
    path = hz.write_record("work_precision", record, args.record) if args.record is not None else None
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharex=True)
    for ax, key, what in zip(axes, ("error", "error_statistical"), ("pathwise (worst realization)", "statistical (ensemble means)")):
        for method in dict.fromkeys(r["method"] for r in points):
            rows = [r for r in points if r["method"] == method and np.isfinite(r.get(key, np.inf))]
            if rows:
                ax.loglog([r["throughput"] for r in rows], [max(r[key], 1e-8) for r in rows], "o-", label=method)
                for r in rows:
                    ax.annotate(f"{r['tol']:.0e}", (r["throughput"], max(r[key], 1e-8)), fontsize=6)
        ax.axhline(0.01, color="k", ls=":", lw=0.8)
        ax.set(xlabel="realization-seconds per wall-second (higher is faster)", ylabel=f"wear error, {what}")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Work-precision, {args.realizations} x {T:g} s, Hs = 4.25 m")
    fig.tight_layout()
    plot = Path(args.out) / "work_precision.png" if args.out else path.with_suffix(".png") if path else Path("results") / "work_precision.png"
    plot.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(plot, dpi=120)
    print(f"wrote {plot}" + (f" and {path}" if path else ""), file=log)
    if args.json:
        print(json.dumps(record, indent=1, default=float))


if __name__ == "__main__":
    main()
