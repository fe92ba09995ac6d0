"""How long a site study takes, and what dominates it: the PacWave file's 32 sea states.

The question: how long does ``wecjax site`` take for a real site on this machine? Runs
``wecjax.site.run_site`` on ``tests/data/site/pacwave_cluster_32.csv`` (MHKiT's 32 PacWave
clusters, or the first ``--sea-states`` of them) with the compressible model,
``--realizations`` x ``--duration`` s per sea state, in a fresh folder, and prints the wall
time, the first sea state's (which holds the one compile) against the median of the rest, and
the solves' share of the wall. The compilation cache is off, so the compile is measured too.

    python benchmarks/site_study.py --json                 # the headline: 32 sea states x 8 x 1500 s
    python benchmarks/site_study.py --sea-states 2 --realizations 1 --duration 50   # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import tempfile
import time
from pathlib import Path

import _harness as hz  # benchmarks/ is sys.path[0]

hz.request_loop_kernels()  # as `wecjax site` does

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)

import numpy as np  # noqa: E402

from wecjax import seastates, site  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "site" / "pacwave_cluster_32.csv"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sea-states", type=int, default=None, help="only the first N sea states of the file")
    ap.add_argument("--realizations", type=int, default=8)
    ap.add_argument("--duration", type=float, default=1500.0)
    ap.add_argument("--t-start", type=float, default=500.0)
    ap.add_argument("--json", action="store_true")
    hz.add_record_option(ap, "site")
    args = ap.parse_args(argv)
    states = hz.first_sea_states(seastates.read_sea_states(DATA), args.sea_states)
    settings = site.SiteSettings(realizations=args.realizations, duration=args.duration, t_start=args.t_start)
    stamps = []

    def progress(line):
        stamps.append((time.perf_counter(), line))
        print(line, flush=True)

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = site.run_site(states, settings, out, progress=progress)
        wall = time.perf_counter() - t0
    seconds = [float(re.search(r": (\d+) s \(", line).group(1)) for _, line in stamps if re.search(r": (\d+) s \(", line)]
    result = {
        "n_sea_states": len(states),
        "realizations": args.realizations,
        "duration": args.duration,
        "wall_seconds": wall,
        "first_sea_state_seconds": seconds[0],
        "median_other_sea_state_seconds": float(np.median(seconds[1:])),
        "solves_share_of_wall": float(sum(seconds) / wall),
        "cores": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "cpu_model": hz.cpu_model(),
        "annual_energy_mwh": summary["annual_energy_mwh"],
        "peak_annual_bore_wear": summary["peak_annual_bore_wear"],
        "n_failed": summary["n_failed"],
        "jax": jax.__version__,
    }
    print(
        json.dumps(result, indent=1)
        if args.json
        else f"{len(states)} sea states x {args.realizations} x {args.duration:.0f} s: {wall:.0f} s wall on {os.cpu_count()} cores; "
        f"first sea state (with the compile) {seconds[0]:.0f} s, the others {result['median_other_sea_state_seconds']:.0f} s each (median)"
    )
    if args.record is not None:
        print(f"record: {hz.write_record('site', result, args.record)}")


if __name__ == "__main__":
    main()
