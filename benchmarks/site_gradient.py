"""What a site gradient costs, forward against reverse mode, for 1, 3 and all 7 design parameters.

The objective is :class:`wecjax.site_design.SiteObjective` on the first ``--sea-states`` PacWave
clusters (``tests/data/site/pacwave_cluster_32.csv``), ``--realizations`` each, ``--duration``
seconds. For each number of free parameters it times, after one compile, the objective alone
(the forward solve) and its value and gradient in both modes (median of ``--repeats``), and
prints each as a ratio to the objective alone, measured in the same run. ``wecjax optimise
--gradient auto`` picks reverse mode from :data:`wecjax.site_design.REVERSE_FROM` free
parameters on, the crossover this measures.

    python benchmarks/site_gradient.py [--sea-states 4] [--realizations 4] [--duration 300] [--json] [--record PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from wecjax.batched import request_loop_kernels

request_loop_kernels()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

from wecjax import design, montecarlo as mc, seastates, site, site_design  # noqa: E402
from wecjax.batched import FusedSolver  # noqa: E402
from wecjax.config import reference_config  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "site" / "pacwave_cluster_32.csv"
NAMES = {1: ["generator_damping"], 3: ["generator_damping", "valve_diameter", "hp_gas_volume"], 7: list(design.DESIGN_BOUNDS)}


def timed(f, repeats):
    jax.block_until_ready(f())  # the compile
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sea-states", type=int, default=4)
    ap.add_argument("--realizations", type=int, default=4)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--record")
    args = ap.parse_args(argv)
    all_states = seastates.read_sea_states(DATA)
    n = args.sea_states
    states = seastates.SeaStates(
        hm0=all_states.hm0[:n],
        te=all_states.te[:n],
        tp=all_states.tp[:n],
        weights=all_states.weights[:n] / all_states.weights[:n].sum(),
        source=f"first {n} PacWave clusters",
    )
    base = reference_config()
    settings = mc.StreamSettings(duration=args.duration, t_start=args.duration / 3, chunk=50.0, soft_width=0.02)
    keys = site_design.site_keys(0, n, args.realizations)
    obj = site_design.SiteObjective(
        seas=site_design.stacked_seas(states),
        weights=jax.numpy.asarray(states.weights),
        start_scale=jax.numpy.asarray(site.start_scale(states.hm0, states.tp)),
        levels=mc.default_levels(base, 0.05),
        settings=settings,
    )
    rows = []
    for k, names in NAMES.items():
        d = design.Design.of(base, names)
        row = {"n_parameters": k}
        plain = FusedSolver(method="kvaerno3", low_rank_newton=False, steps_per_write=32, max_lanes=8)
        objective = eqx.filter_jit(lambda d: design.evaluate(d, keys, obj, base, solver=plain)[0])
        row["objective_seconds"] = timed(lambda: objective(d), args.repeats)
        for mode in ("forward", "reverse"):
            solver = FusedSolver(method="kvaerno3", low_rank_newton=False, differentiation=mode, steps_per_write=32, max_lanes=8)
            step = eqx.filter_jit(lambda d, solver=solver: design.value_and_grad(d, keys, obj, base, solver=solver))
            row[f"{mode}_seconds"] = timed(lambda: step(d), args.repeats)
            row[f"{mode}_over_objective"] = row[f"{mode}_seconds"] / row["objective_seconds"]
        rows.append(row)
        print(
            f"{k} parameters: objective {row['objective_seconds']:.2f} s; value and gradient forward {row['forward_over_objective']:.2f}x, "
            f"reverse {row['reverse_over_objective']:.2f}x the objective",
            flush=True,
        )
    result = {
        "rows": rows,
        "sea_states": n,
        "realizations": args.realizations,
        "duration": args.duration,
        "cores": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "jax": jax.__version__,
    }
    if args.json:
        print(json.dumps(result, indent=1))
    if args.record:
        Path(args.record).parent.mkdir(parents=True, exist_ok=True)
        Path(args.record).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
