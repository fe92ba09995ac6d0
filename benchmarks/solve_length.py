"""How long one batched solve of the fused streaming statistics should be (FusedSolver.solve_length).

The fused ensemble statistics (``montecarlo.ensemble_statistics`` with a ``FusedSolver``) integrate
the whole batch in one lockstep loop, and every lane waits at the end of a solve for the slowest
lane. With one solve per 50 s streaming chunk that is 30 waits in a 1500 s record; a longer solve
spans several chunks and folds its samples chunk by chunk, so the statistics do not change, only
how often the lanes wait (and the memory of the sample buffer, which holds one solve).

For each ``--solve-lengths`` value: one jitted call of ``--realizations`` x ``--duration`` s
(reference machine, Hs = 4.25 m, the throughput case's settings: 50 s chunks, statistics from
500 s, no soft counts), at ``--tol``, in this process; the fastest of ``--repeats`` calls after the
compiling one. Printed: the wall and its ratio to the first length (the baseline, measured in the
same run), the mean step attempts per realization, and how far the bore-wear profile and the
ring wear move against the first length (the same statistics from a different step sequence:
they agree to the solver's accuracy).

    python benchmarks/solve_length.py [--realizations 32] [--duration 1500] [--tol 1e-5]
        [--solve-lengths 50 300 1500] [--json]
"""

import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import wecjax  # noqa: E402
from wecjax import batched  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402
from wecjax.wear import bore_wear_rate, ring_wear_rate  # noqa: E402

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _harness import cpu_model  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=32)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--tol", type=float, default=1e-5)
    p.add_argument("--solve-lengths", type=float, nargs="+", default=[50.0, 300.0, 1500.0])
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    params = wecjax.reference_config()
    sea = wecjax.SeaState(4.25, 9.5)
    levels = mc.default_levels(params, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(2026), args.realizations)
    settings = mc.StreamSettings(
        duration=args.duration, t_start=min(500.0, args.duration / 3), chunk=50.0, soft_width=None, rtol=args.tol, atol=args.tol, max_steps_per_chunk=400_000
    )
    rows, base = [], None
    for length in args.solve_lengths:
        solver = batched.FusedSolver(solve_length=length)
        fn = jax.jit(lambda pp, k, solver=solver: mc.ensemble_statistics(pp, sea, k, levels, settings=settings, solver=solver))
        t0 = time.perf_counter()
        sums = jax.block_until_ready(fn(params, keys))
        first = time.perf_counter() - t0
        walls = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            sums = jax.block_until_ready(fn(params, keys))
            walls.append(time.perf_counter() - t0)
        s = jax.device_get(sums)
        bore = np.asarray(bore_wear_rate(s.pressure_at_crossings, s.time[:, None]))
        ring = np.asarray(ring_wear_rate(s.ring, s.time))
        row = {
            "solve_length_s": length,
            "chunks_per_solve": solver.chunks_per_solve(settings.n_chunks, settings.chunk),
            "wall_s": min(walls),
            "compile_s": max(first - min(walls), 0.0),
            "mean_steps": float(np.mean(s.num_steps)),
            "failed": int(np.sum(s.result != 0)),
        }
        if base is None:
            base = row | {"bore": bore, "ring": ring}
        row["speedup_vs_first"] = base["wall_s"] / row["wall_s"]
        row["bore_change"] = float(np.max(np.abs(bore - base["bore"])) / np.max(np.abs(base["bore"])))
        row["ring_change"] = float(np.max(np.abs(ring / base["ring"] - 1)))
        rows.append(row)
        print(
            f"solve length {length:g} s ({row['chunks_per_solve']} chunks): {row['wall_s']:.2f} s "
            f"({row['speedup_vs_first']:.2f}x the first), compile {row['compile_s']:.1f} s, "
            f"{row['mean_steps'] / 1e3:.1f}k steps per realization, bore profile moves {row['bore_change']:.1e}, "
            f"ring {row['ring_change']:.1e}, failed {row['failed']}",
            file=log,
            flush=True,
        )
    if args.json:
        print(json.dumps({"machine": cpu_model(), "realizations": args.realizations, "duration_s": args.duration, "tol": args.tol, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
