"""All cores, then many machines: the study in one process, on Dask workers, and with JAX sharding.

Runs the compressible Monte Carlo study (``wecjax.study.run_study``, reference machine,
Hs = 4.25 m) of ``--realizations`` x ``--duration`` s in batches of ``--batch``, each
configuration in a fresh subprocess and a fresh output folder:

* ``in-process``: one process, batches one after another (XLA's CPU code may use several
  threads for one batch);
* ``dask-N``: a Dask ``LocalCluster`` of N single-threaded worker processes, one task per
  batch (``wecjax run --workers N``; on a cluster, ``--scheduler ADDRESS``);
* ``sharded-D``: JAX alone, the whole ensemble as one vmapped call whose realizations are
  sharded over D host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=D``).

Reports the wall time (compile included: each worker compiles once), the speed-up over the
in-process run and over one Dask worker, and whether the Dask runs with 1 and N workers gave
bit-identical batches.

    python benchmarks/distributed.py [--realizations 16 --batch 4 --duration 300 --workers 1 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

STUDY = r"""
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
from wecjax.study import StudySettings, run_study
n, batch, duration, workers, out = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
s = StudySettings(realizations=n, batch=batch, duration=duration, t_start=duration / 3, incompressible=False)
client = None
if workers > 0:
    from dask.distributed import Client, LocalCluster
    client = Client(LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None))
t = time.perf_counter()
summary = run_study(s, out, client=client)
wall = time.perf_counter() - t
if client is not None:
    client.close()
print(json.dumps({"wall_s": wall, "bore_peak": max(summary["bore_wear_rate"]), "n": summary["n_realizations"]}))
"""

SHARDED = r"""
import json, os, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
import wecjax
from wecjax import montecarlo as mc
n, duration = int(sys.argv[1]), float(sys.argv[2])
params = wecjax.reference_config()
levels = mc.default_levels(params, 0.02)
settings = mc.StreamSettings(duration=duration, t_start=duration / 3)
keys = jax.random.split(jax.random.PRNGKey(0), n)
mesh = Mesh(np.array(jax.devices()), ("r",))
keys = jax.device_put(keys, NamedSharding(mesh, P("r")))
t = time.perf_counter()
sums = jax.block_until_ready(mc.ensemble_statistics(params, wecjax.SeaState(4.25, 9.5), keys, levels, settings=settings))
wall = time.perf_counter() - t
print(json.dumps({"wall_s": wall, "devices": jax.device_count(), "failed": int((np.asarray(sums.result) != 0).sum())}))
"""


def run(code, args, env=None):
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env)
    if out.returncode:
        sys.exit(f"child failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=16)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--workers", type=int, nargs="+", default=[1, os.cpu_count() or 1])
    p.add_argument("--devices", type=int, nargs="+", default=[1, os.cpu_count() or 1])
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        rows["in-process"] = run(STUDY, [args.realizations, args.batch, args.duration, 0, f"{tmp}/inproc"])
        print(f"in-process: {rows['in-process']['wall_s']:.1f} s", file=log, flush=True)
        for w in args.workers:
            rows[f"dask-{w}"] = run(STUDY, [args.realizations, args.batch, args.duration, w, f"{tmp}/dask{w}"])
            print(f"dask, {w} workers: {rows[f'dask-{w}']['wall_s']:.1f} s", file=log, flush=True)
        import numpy as np

        identical = None
        if len(args.workers) > 1:
            a, b = Path(tmp) / f"dask{args.workers[0]}" / "batches", Path(tmp) / f"dask{args.workers[-1]}" / "batches"
            identical = True
            for f in sorted(a.glob("*.npz")):
                with np.load(f) as x, np.load(b / f.name) as y:
                    identical &= all(np.array_equal(x[k], y[k]) for k in x.files)
            print(f"dask {args.workers[0]} vs {args.workers[-1]} workers: batches bit-identical: {identical}", file=log)
    for d in args.devices:
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={d}")
        rows[f"sharded-{d}"] = run(SHARDED, [args.realizations, args.duration], env=env)
        print(f"JAX sharding over {d} host devices: {rows[f'sharded-{d}']['wall_s']:.1f} s", file=log, flush=True)
    base = rows["in-process"]["wall_s"]
    one = rows.get(f"dask-{args.workers[0]}", {}).get("wall_s")
    for k, r in rows.items():
        r["speedup_vs_in_process"] = base / r["wall_s"]
        if one and k.startswith("dask"):
            r["speedup_vs_one_worker"] = one / r["wall_s"]
        print(f"  {k:12s}: {r['wall_s']:7.1f} s, x{r['speedup_vs_in_process']:.2f} vs in-process"
              + (f", x{r['speedup_vs_one_worker']:.2f} vs 1 worker" if "speedup_vs_one_worker" in r else ""), file=log)
    if args.json:
        print(json.dumps({"runs": rows, "identical_across_worker_counts": identical, "realizations": args.realizations,
                          "batch": args.batch, "duration_s": args.duration, "nproc": os.cpu_count()}, indent=1))


if __name__ == "__main__":
    main()
