"""Why pinning a process to one CPU makes the fused solver faster: XLA's thread-pool size, or the pin?

XLA's CPU runtime sizes its thread pool from the CPUs the process may run on when JAX starts.
Each mode below runs one 32-lane x ``--duration`` s fused Kvaerno4 solve (reference machine,
Hs = 4.25 m, from rest, tol 1e-4; ``profile_fused.fused_case``) in a fresh process, fastest of
``--repeats`` after the compile:

* ``default``: nothing done (the process may run on every CPU; a pool of that size);
* ``narrow``: pinned to the first CPU before JAX starts (pool of one; pinned);
* ``narrow-widen``: pinned before JAX starts, every thread unpinned after (pool of one; free);
* ``wide-narrow``: JAX started unpinned, every thread pinned after (pool of all; pinned);

then, with two JAX CPU devices in one process (``wecjax run --devices 2``), one batch on one
device and one batch on each device at once (``devices2``), against two processes pinned to
one CPU each running one batch each at once (``two-pinned``; what ``wecjax run --workers 2``
and ``throughput.py``'s pools do).

    python benchmarks/pinning.py [--duration 50] [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

CHILD = r"""
import json, os, sys, time
mode, duration, repeats, start_at = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
cpus = sorted(os.sched_getaffinity(0))
def pin_all(cpus):
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), set(cpus))
        except OSError:
            pass
if mode in ("narrow", "narrow-widen"):
    os.sched_setaffinity(0, {cpus[0]})
if mode.startswith("pinned-"):
    os.sched_setaffinity(0, {cpus[int(mode.split("-")[1]) % len(cpus)]})
sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
import jax
jax.config.update("jax_enable_x64", True)
if mode == "devices2":
    jax.config.update("jax_num_cpu_devices", 2)
devices = jax.devices()
threads_at_start = len(os.listdir("/proc/self/task"))
if mode == "narrow-widen":
    pin_all(cpus)
if mode == "wide-narrow":
    pin_all(cpus[:1])
from profile_fused import fused_case
from wecjax import batched
case = fused_case(32, duration, 1e-4, batched.FusedSolver(method="kvaerno4"))
args = [(jax.device_put(case.u0, d), jax.device_put(case.exc, d)) for d in devices]
def go(which):
    t0 = time.perf_counter()
    jax.block_until_ready([case.solve(*args[i]) for i in which])
    return time.perf_counter() - t0
go(range(len(devices)))
while time.time() < start_at:
    time.sleep(0.01)
out = {"mode": mode, "threads_at_jax_start": threads_at_start, "wall_s": min(go([0]) for _ in range(repeats))}
if mode == "devices2":
    out["both_devices_wall_s"] = min(go([0, 1]) for _ in range(repeats))
print(json.dumps(out))
"""


def child(mode, duration, repeats, start_at=0.0):
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, mode, str(duration), str(repeats), str(start_at)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )


def result(proc):
    out, _ = proc.communicate()
    if proc.returncode:
        sys.exit(f"child failed (rc {proc.returncode})")
    return json.loads(out.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=50.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if not hasattr(os, "sched_setaffinity"):
        sys.exit("needs os.sched_setaffinity (Linux)")
    log = sys.stderr if args.json else sys.stdout
    rows = {}
    for mode in ("default", "narrow", "narrow-widen", "wide-narrow", "devices2"):
        rows[mode] = result(child(mode, args.duration, args.repeats))
        extra = f", both devices at once {rows[mode]['both_devices_wall_s']:.3f} s" if mode == "devices2" else ""
        print(
            f"{mode:13s}: one batch {rows[mode]['wall_s']:.3f} s{extra} ({rows[mode]['threads_at_jax_start']} threads when JAX started)", file=log, flush=True
        )
    start_at = time.time() + 60.0  # both compile first, then time together
    procs = [child(f"pinned-{i}", args.duration, args.repeats, start_at) for i in range(2)]
    pair = [result(q) for q in procs]
    rows["two-pinned"] = {"walls_s": [r["wall_s"] for r in pair], "wall_s": max(r["wall_s"] for r in pair)}
    print(f"two pinned processes at once: {rows['two-pinned']['walls_s']} s (one batch each)", file=log)
    base = rows["default"]["wall_s"]
    for mode in ("narrow", "narrow-widen", "wide-narrow"):
        rows[mode]["speedup_vs_default"] = base / rows[mode]["wall_s"]
    rows["two-pinned"]["speedup_vs_devices2"] = rows["devices2"]["both_devices_wall_s"] / rows["two-pinned"]["wall_s"]
    for mode, r in rows.items():
        if "speedup_vs_default" in r:
            print(f"  {mode:13s}: x{r['speedup_vs_default']:.2f} the default", file=log)
    print(f"  two pinned processes: x{rows['two-pinned']['speedup_vs_devices2']:.2f} two devices in one process", file=log)
    if args.json:
        print(json.dumps({"runs": rows, "duration_s": args.duration, "batch": 32, "nproc": os.cpu_count()}, indent=1))


if __name__ == "__main__":
    main()
