"""Work-precision: error of the wear profile against wall time, for the solver settings considered.

The case and the error are those of ``throughput.py`` (``_harness.py``): reference machine,
Hs = 4.25 m, ``--realizations`` x ``--duration`` s, the wear-profile error against a
Kvaerno3 rtol = atol = 1e-9 reference. Each wecjax variant (solver, controller) runs at each
of ``--tolerances``: its wall time (the fastest of ``--repeats`` calls after compiling, default 1) and error are
one point.
``--foreign throughput.json`` adds the scipy and CVODES points of a ``throughput.py --json``
run made with the same case. Writes work_precision.png and, with ``--json``, the points.

    python benchmarks/work_precision.py --json > wp.json       # ~25 min here
    python benchmarks/work_precision.py --duration 300 --t-start 100 --tolerances 1e-4 1e-6
    python benchmarks/work_precision.py --json --loop-kernels --realizations 4 --tolerances 1e-3 5e-4 2e-4 1e-4 \
        --variants "fused Kvaerno4 (wecjax.batched), PID (0.2, 0.4) [fast path]"   # throughput.py's solver ("fused")
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _harness as hz  # noqa: E402

import wecjax  # noqa: E402
from wecjax import batched  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402

VARIANTS = {
    "fused Kvaerno3 (wecjax.batched), PID (0.2, 0.4)": dict(solver="fused-kvaerno3", pcoeff=0.2, icoeff=0.4),
    "fused Kvaerno3 without the valve-aware Newton iteration": dict(solver="fused-plain", pcoeff=0.2, icoeff=0.4),
    "fused Rodas3 (wecjax.batched), PID (0.2, 0.4)": dict(solver="fused-rodas3", pcoeff=0.2, icoeff=0.4),
    # wecjax run's fused solver (wecjax.study.fused_solver): Kvaerno4, but since 2026-12-21 Kvaerno3 at tolerances
    # looser than 2e-5 (1e-5 until 2026-12-22) with --loop-kernels (the name is kept for the older records and commands)
    "fused Kvaerno4 (wecjax.batched), PID (0.2, 0.4) [fast path]": dict(solver="fused", pcoeff=0.2, icoeff=0.4),
    "fused Kvaerno4, 2 Newton iterations": dict(solver="fused-kvaerno4-newton2", pcoeff=0.2, icoeff=0.4),
    # "fused" at a loose tolerance with at most 3 iterations: Kvaerno3 since 2026-12-21 with --loop-kernels (name kept)
    "fused Kvaerno4, at most 3 Newton iterations": dict(solver="fused-newton3", pcoeff=0.2, icoeff=0.4),
    "fused Kvaerno4 with the loose-tolerance settings (cuts, filter, 5 iterations; 'fused' before 2026-12-21)": dict(
        solver="fused-kvaerno4-loose", pcoeff=0.2, icoeff=0.4
    ),
    # the two sides of wecjax run's switch (2e-5; 1e-5 until 2026-12-22), each at every tolerance (with --loop-kernels)
    "fused Kvaerno3 with the loose-tolerance settings at every tolerance": dict(solver="fused-loose", pcoeff=0.2, icoeff=0.4),
    "fused Kvaerno4 with the tight-tolerance settings at every tolerance": dict(solver="fused-tight", pcoeff=0.2, icoeff=0.4),
    # the loose settings as they were until 2026-12-22 (late night): no samples check, X and V at the tolerance
    "fused Kvaerno3 with the loose-tolerance settings before 2026-12-22 (late night)": dict(
        solver="fused-loose:check_samples_at_switches=False,state_tolerance_factors=()", pcoeff=0.2, icoeff=0.4
    ),
    "Kvaerno3, PID (0.2, 0.4) [default]": dict(solver="Kvaerno3", pcoeff=0.2, icoeff=0.4),
    "Kvaerno3, I controller": dict(solver="Kvaerno3", pcoeff=0.0, icoeff=1.0),
    "Kvaerno4, PID (0.2, 0.4)": dict(solver="Kvaerno4", pcoeff=0.2, icoeff=0.4),
    "Kvaerno5, PID (0.2, 0.4)": dict(solver="Kvaerno5", pcoeff=0.2, icoeff=0.4),
    "Rodas3 (wecjax.solvers), PID (0.2, 0.4)": dict(solver="Rodas3", pcoeff=0.2, icoeff=0.4),
    "Ros3p (wecjax.solvers), PID (0.2, 0.4)": dict(solver="Ros3p", pcoeff=0.2, icoeff=0.4),
}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=2)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--t-start", type=float, default=500.0)
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-3, 1e-4, 1e-5, 1e-6, 1e-7])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), help="names from VARIANTS")
    p.add_argument("--foreign", help="a throughput.py --json record to overlay")
    p.add_argument("--reference-cache", default="results/benchmarks/reference.npz", help="shared with throughput.py")
    p.add_argument("--out", default="results")
    p.add_argument(
        "--loop-kernels",
        action="store_true",
        help="request XLA's whole-loop kernels first, as wecjax run and throughput.py do "
        "(wecjax.batched.request_loop_kernels); the 'fused' variant then has throughput.py's settings",
    )
    p.add_argument("--repeats", type=int, default=1, help="timed calls per point after the first; the fastest is kept")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if args.loop_kernels and not batched.request_loop_kernels():
        sys.exit("request_loop_kernels needs a process whose JAX backend has not started")
    log = sys.stderr if args.json else sys.stdout
    params = wecjax.reference_config()
    sea = wecjax.SeaState(4.25, 9.5)
    levels = mc.default_levels(params, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(0), args.realizations)
    T, t0 = args.duration, args.t_start
    ref = hz.reference(params, sea, keys, levels, T, t0, cache=args.reference_cache)
    print(
        f"reference: Kvaerno3 1e-9{' (cached)' if ref['cached'] else ''}, {ref['wall_s']:.0f} s, {ref['steps']:.0f} steps per realization", file=log, flush=True
    )
    points = []
    for name in args.variants:
        for tol in args.tolerances:
            r = hz.wecjax_wear(params, sea, keys, levels, T, t0, rtol=tol, atol=tol, repeats=args.repeats, **VARIANTS[name])
            per = hz.realization_errors(r["bore"], r["ring"], ref)
            err = max(per) if r["ok"] else float("inf")
            row = {
                "method": f"wecjax {name}",
                "tol": tol,
                "error": err,
                "per_realization_error": per,
                "wall_s": r["wall_s"],
                "throughput": args.realizations * T / r["wall_s"],
                "steps": r["steps"],
                "failed": r["failed"],
            }
            points.append(row)
            print(
                f"{row['method']:45s} tol {tol:6.0e}: error {err:.2e}, {row['throughput']:7.1f} realization-s per wall-s, "
                f"{r['steps']:.0f} steps, failed {r['failed']}",
                file=log,
                flush=True,
            )
    if args.foreign:
        rec = json.loads(Path(args.foreign).read_text())
        for row in rec["ladder"]:
            if not row["method"].startswith("wecjax"):
                points.append({**row, "method": f"{row['method']} ({rec['processes']} processes)"})
    fig, ax = plt.subplots(figsize=(8, 5))
    for method in dict.fromkeys(r["method"] for r in points):
        rows = [r for r in points if r["method"] == method and np.isfinite(r["error"])]
        if rows:
            ax.loglog([r["throughput"] for r in rows], [max(r["error"], 1e-8) for r in rows], "o-", label=method)
            for r in rows:
                ax.annotate(f"{r['tol']:.0e}", (r["throughput"], max(r["error"], 1e-8)), fontsize=6)
    ax.axhline(0.01, color="k", ls=":", lw=0.8)
    ax.set(
        xlabel="realization-seconds per wall-second (higher is faster)",
        ylabel="wear-profile error",
        title=f"Work-precision, {args.realizations} x {T:g} s, Hs = 4.25 m",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "work_precision.png", dpi=120)
    print(f"wrote {out / 'work_precision.png'}", file=log)
    if args.json:
        print(
            json.dumps(
                {
                    "points": points,
                    "realizations": args.realizations,
                    "duration_s": T,
                    "t_start_s": t0,
                    "loop_kernels": batched.loop_kernels_active(),
                    "repeats": args.repeats,
                    "cpu_model": hz.cpu_model(),
                },
                indent=1,
                default=float,
            )
        )


if __name__ == "__main__":
    main()
