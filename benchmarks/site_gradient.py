"""What a site gradient costs, forward against reverse mode, for 1, 3 and all 7 design parameters.

The question: which gradient mode should ``wecjax optimise`` use for a site objective? The
objective is :class:`wecjax.site_design.SiteObjective` on the first ``--sea-states`` PacWave
clusters (``tests/data/site/pacwave_cluster_32.csv``), ``--realizations`` each, ``--duration``
seconds. For each number of free parameters (``--parameters``) it times, after one compile, the
objective alone and its value and gradient in both modes (median of ``--repeats``), and prints
each as a ratio to the objective alone, measured in the same run. ``wecjax optimise --gradient
auto`` picks reverse mode from :data:`wecjax.site_design.REVERSE_FROM` free parameters on, the
crossover this measures.

    python benchmarks/site_gradient.py --json                       # the headline: 4 sea states x 4 x 300 s
    python benchmarks/site_gradient.py --sea-states 1 --realizations 1 --duration 50 --parameters 1 --repeats 1   # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import _harness as hz  # benchmarks/ is sys.path[0]

hz.request_loop_kernels()  # as `wecjax optimise` does

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

from wecjax import design, montecarlo as mc, seastates, site, site_design  # noqa: E402
from wecjax.config import reference_config  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "site" / "pacwave_cluster_32.csv"


def design_names(*names):
    """The design parameters named, as ``design.DESIGN_BOUNDS`` spells them (the dotted paths, e.g.
    "motor.generator_damping", or before them the short names, "generator_damping")."""
    return [k for n in names for k in design.DESIGN_BOUNDS if k.replace(".", "_").endswith(n)]


NAMES = {1: design_names("generator_damping"), 3: design_names("generator_damping", "valve_diameter", "hp_gas_volume"), 7: list(design.DESIGN_BOUNDS)}


def timed(f, repeats):
    jax.block_until_ready(f())  # the compile
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sea-states", type=int, default=4)
    ap.add_argument("--realizations", type=int, default=4)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--modes", nargs="+", choices=("forward", "reverse"), default=["forward", "reverse"])
    ap.add_argument("--parameters", type=int, nargs="+", choices=sorted(NAMES), default=sorted(NAMES), help="numbers of free parameters to time")
    ap.add_argument("--json", action="store_true")
    hz.add_record_option(ap, "site")
    args = ap.parse_args(argv)
    n = args.sea_states
    states = hz.first_sea_states(seastates.read_sea_states(DATA), n)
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
    for k in args.parameters:
        names = NAMES[k]
        d = design.Design.of(base, names)
        row = {"n_parameters": k}
        objective = eqx.filter_jit(lambda d: design.evaluate(d, keys, obj, base, solver=hz.optimise_solver("forward"))[0])
        row["objective_seconds"] = timed(lambda: objective(d), args.repeats)
        for mode in args.modes:
            solver = hz.optimise_solver(mode)
            step = eqx.filter_jit(lambda d, solver=solver: design.value_and_grad(d, keys, obj, base, solver=solver))
            row[f"{mode}_seconds"] = timed(lambda: step(d), args.repeats)
            row[f"{mode}_over_objective"] = row[f"{mode}_seconds"] / row["objective_seconds"]
        rows.append(row)
        ratios = ", ".join(f"{mode} {row[f'{mode}_over_objective']:.2f}x" for mode in args.modes)
        print(f"{k} parameters: objective {row['objective_seconds']:.2f} s; value and gradient {ratios} the objective", flush=True)
    result = {
        "rows": rows,
        "sea_states": n,
        "realizations": args.realizations,
        "duration": args.duration,
        "cores": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "cpu_model": hz.cpu_model(),
        "jax": jax.__version__,
    }
    if args.json:
        print(json.dumps(result, indent=1))
    if args.record is not None:
        print(f"record: {hz.write_record('site', result, args.record)}")


if __name__ == "__main__":
    main()
