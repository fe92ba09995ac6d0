"""All cores, then many machines: the study in one process, on JAX devices, and on Dask workers.

The question: how much faster does a study run on all of this machine's cores, by each of the
ways ``wecjax run`` offers, and does the answer depend on how it was spread?

Runs the compressible Monte Carlo study (``wecjax.study.run_study``, reference machine,
Hs = 4.25 m) of ``--realizations`` x ``--duration`` s in batches of ``--batch``, each
configuration in a fresh process and a fresh output folder, compile included:

* ``in-process``: one process, one JAX device, batches one after another;
* ``devices-D``: one process with D JAX CPU devices (``wecjax run --devices D``, the default: one
  per core), D batches at once, one per device (``montecarlo.sharded_ensemble_statistics``);
* ``dask-N``: a Dask ``LocalCluster`` of N single-threaded workers, each pinned to its own CPU,
  one task per batch (``wecjax run --workers N``; on a cluster, ``--scheduler ADDRESS``); with
  ``--unpinned`` also ``dask-N-unpinned`` (``--no-pin``).

Reports each wall time, the speed-up over the in-process run and over one Dask worker, whether
the Dask runs with the first and last worker counts gave bit-identical batches, and how far the
D-device batches are from the one-device ones. ``--loop-kernels`` asks for loop kernels in every
configuration first, as ``wecjax run`` does.

    python benchmarks/scaling.py --json --realizations 32 --batch 16 --duration 1500 --workers 1 2 --devices 2 --loop-kernels   # the headline
    python benchmarks/scaling.py --realizations 2 --batch 1 --duration 50 --workers 1 --devices 1   # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import _harness as hz  # benchmarks/ is sys.path[0]; the children get it on PYTHONPATH (run_child)

STUDY = r"""
import json, sys, time
if sys.argv[8] == "loop-kernels":
    import _harness as hz
    hz.request_loop_kernels()  # as wecjax run does, before JAX starts; LocalCluster workers inherit it
import jax
n, batch, duration, workers, devices, out, pin = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), sys.argv[6], sys.argv[7] == "pin"
jax.config.update("jax_num_cpu_devices", devices)
jax.config.update("jax_enable_x64", True)
from wecjax.study import StudySettings, run_study
s = StudySettings(realizations=n, batch=batch, duration=duration, t_start=duration / 3, incompressible=False)
client = None
if workers > 0:
    from wecjax.cluster import local_client
    client = local_client(workers, pin=pin)
t = time.perf_counter()
summary = run_study(s, out, client=client)
wall = time.perf_counter() - t
if client is not None:
    client.close()  # and its LocalCluster
print(json.dumps({"wall_s": wall, "bore_peak": max(summary["bore_wear_rate"]), "n": summary["n_realizations"]}))
"""


def _difference(a: Path, b: Path) -> float:
    """Largest relative difference of the ring wear and energy sums between two studies' batches."""
    import numpy as np

    worst = 0.0
    for f in sorted((a / "batches").glob("*.npz")):
        with np.load(f) as x, np.load(b / "batches" / f.name) as y:
            for k in ("ring", "energy"):
                worst = max(worst, float(np.max(np.abs(y[k] / x[k] - 1))))
    return worst


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=16)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--workers", type=int, nargs="*", default=[1, os.cpu_count() or 1], help="Dask worker counts (none: no Dask runs)")
    p.add_argument("--devices", type=int, nargs="+", default=[os.cpu_count() or 1], help="in-process device counts besides 1")
    p.add_argument("--unpinned", action="store_true", help="also run each Dask configuration with unpinned workers")
    p.add_argument("--loop-kernels", action="store_true", help="every configuration asks for loop kernels first as wecjax run does")
    p.add_argument("--json", action="store_true")
    hz.add_record_option(p, "scaling")
    args = p.parse_args()
    lk = "loop-kernels" if args.loop_kernels else "-"
    log = sys.stderr if args.json else sys.stdout
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        rows["in-process"] = hz.run_child(STUDY, [args.realizations, args.batch, args.duration, 0, 1, f"{tmp}/inproc", "-", lk])
        print(f"in-process, 1 device: {rows['in-process']['wall_s']:.1f} s", file=log, flush=True)
        for d in (d for d in args.devices if d > 1):
            rows[f"devices-{d}"] = hz.run_child(STUDY, [args.realizations, args.batch, args.duration, 0, d, f"{tmp}/dev{d}", "-", lk])
            rows[f"devices-{d}"]["max_relative_difference_to_one_device"] = _difference(Path(tmp) / "inproc", Path(tmp) / f"dev{d}")
            print(
                f"in-process, {d} devices: {rows[f'devices-{d}']['wall_s']:.1f} s; batches differ from the 1-device ones by "
                f"{rows[f'devices-{d}']['max_relative_difference_to_one_device']:.1e} at most (ring, energy)",
                file=log,
                flush=True,
            )
        for w in args.workers:
            for suffix in ("", "-unpinned") if args.unpinned else ("",):
                key = f"dask-{w}{suffix}"
                rows[key] = hz.run_child(STUDY, [args.realizations, args.batch, args.duration, w, 1, f"{tmp}/{key}", "-" if suffix else "pin", lk])
                print(f"dask, {w} workers{', unpinned' if suffix else ', pinned'}: {rows[key]['wall_s']:.1f} s", file=log, flush=True)
        import numpy as np

        identical = None
        if len(args.workers) > 1:
            a, b = Path(tmp) / f"dask-{args.workers[0]}" / "batches", Path(tmp) / f"dask-{args.workers[-1]}" / "batches"
            identical = True
            for f in sorted(a.glob("*.npz")):
                with np.load(f) as x, np.load(b / f.name) as y:
                    identical &= all(np.array_equal(x[k], y[k]) for k in x.files)
            print(f"dask {args.workers[0]} vs {args.workers[-1]} workers (pinned): batches bit-identical: {identical}", file=log)
    base = rows["in-process"]["wall_s"]
    one = rows.get(f"dask-{args.workers[0]}", {}).get("wall_s") if args.workers else None
    for k, r in rows.items():
        r["speedup_vs_in_process"] = base / r["wall_s"]
        if one and k.startswith("dask") and not k.endswith("unpinned"):
            r["speedup_vs_one_worker"] = one / r["wall_s"]
        print(
            f"  {k:12s}: {r['wall_s']:7.1f} s, x{r['speedup_vs_in_process']:.2f} vs in-process"
            + (f", x{r['speedup_vs_one_worker']:.2f} vs 1 worker" if "speedup_vs_one_worker" in r else ""),
            file=log,
        )
    record = {
        "runs": rows,
        "identical_across_worker_counts": identical,
        "realizations": args.realizations,
        "batch": args.batch,
        "duration_s": args.duration,
        "nproc": os.cpu_count(),
        "cpu_model": hz.cpu_model(),
        "loop_kernels": args.loop_kernels,
    }
    if args.record is not None:
        print(f"record: {hz.write_record('scaling', record, args.record)}", file=log)
    if args.json:
        print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
