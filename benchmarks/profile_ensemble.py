"""Where a fused ensemble's time goes, kernel by kernel, from a ``jax.profiler`` trace.

The question: what does a study spend its time on? This traces the streaming wear statistics of
the throughput case as ``wecjax run`` runs them (with ``--statistics wear``, returning the wear's
sums alone, as ``throughput.py``'s headline times them; Hs = 4.25 m, Tp = 9.5 s,
``--realizations`` x ``--duration`` s, statistics from ``--t-start``, the fused solver of
``wecjax run`` at ``--tol`` or the one ``--solver`` names, loop kernels, one process). Run it pinned to one CPU
(``taskset -c 1``) for the one-thread picture of a pool worker. After a compile and one untimed
call, ``--calls`` calls are traced; the script prints the wall per call and the XLA kernels that
took the most time per call, with how often each ran. A loop compiled as one kernel shows as
one entry: the fused solver's inner loop of ``steps_per_write`` step attempts is the ``call.*``
run once per group of steps; the outer ``while.*`` entry contains it.

It also sums the kernels by the wecjax function each was traced from (the innermost one, from
the compiled program's stack frames; the ``while.*`` entries, which contain others, left out),
and reports the share of that time spent in the fused solve (``wecjax/fused``: the step loop,
its sample writes and buffer) against the statistics' fold, the excitation tables and the rest:
a cost that does not follow the step count.

It also answers whether lanes in lockstep waste the loop's work: the lanes of a group
(``Batching.max_lanes``) step together, so a group runs as many loop iterations as its slowest
lane takes step attempts. ``lockstep_efficiency`` is the step attempts taken over those the
groups' slowest lanes imply (1: no lane waits; an upper bound, as lanes also wait for each other
at each solve's end), and ``us_per_lane_step`` the wall per step attempt of one lane.

    taskset -c 1 python benchmarks/profile_ensemble.py --json --tol 2e-4      # the headline
    python benchmarks/profile_ensemble.py --realizations 2 --duration 50 --t-start 10 --calls 1 --top 5   # a quick look
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import sys
import tempfile
import time

import _harness as hz  # benchmarks/ is sys.path[0]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=8)
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--t-start", type=float, default=100.0)
    p.add_argument("--tol", type=float, default=1e-4)
    p.add_argument(
        "--solver",
        default="fused",
        help="a fused solver by the harness's names, with settings replaced, e.g. fused-loose:newton.iterations=3 (default: what wecjax run runs at --tol)",
    )
    p.add_argument(
        "--statistics",
        choices=hz.STATISTICS,
        default="all",
        help="what the traced call returns: every sum wecjax run reports (all), or the wear's alone, as throughput.py's headline times (wear)",
    )
    p.add_argument("--calls", type=int, default=2)
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--json", action="store_true")
    hz.add_record_option(p, "profile_ensemble")
    args = p.parse_args()
    if not hz.request_loop_kernels():
        sys.exit("request_loop_kernels needs a process whose JAX backend has not started")
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import wecjax
    from wecjax import montecarlo as mc

    params = wecjax.reference_config()
    sea = wecjax.SeaState(4.25, 9.5)
    levels = mc.default_levels(params, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(0), args.realizations)
    solver = hz.make_solver(args.solver, args.tol)
    if not isinstance(solver, wecjax.fused.FusedSolver):
        sys.exit(f"--solver must name a fused solver, not {args.solver!r}")
    settings = hz.stream_settings(args.duration, args.t_start, rtol=args.tol, atol=args.tol)
    t = time.perf_counter()

    # Compiled ahead of time, so that the program whose kernels are traced is the one whose text
    # names their sources (_by_source), with one compile.
    def call(prm, k):
        return hz.returned_sums(mc.ensemble_statistics(prm, sea, k, levels, settings=settings, solver=solver), args.statistics)

    fn = jax.jit(call).lower(params, keys).compile()
    sums = jax.block_until_ready(fn(params, keys))
    first = time.perf_counter() - t
    t = time.perf_counter()
    sums = jax.block_until_ready(fn(params, keys))
    wall = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as tmp:
        jax.profiler.start_trace(tmp, create_perfetto_trace=True)
        for _ in range(args.calls):
            jax.block_until_ready(fn(params, keys))
        jax.profiler.stop_trace()
        path = glob.glob(f"{tmp}/**/*perfetto_trace.json.gz", recursive=True)[-1]
        events = json.load(gzip.open(path))
    events = events["traceEvents"] if isinstance(events, dict) else events
    total, count = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith(("ThunkExecutor", "$", "end:")):
            total[e["name"]] += e["dur"]
            count[e["name"]] += 1
    out = sys.stderr if args.json else sys.stdout
    print(
        f"{args.realizations} x {args.duration:g} s at {args.tol:g}: compile + first call {first:.1f} s, "
        f"a call {wall * 1e3:.1f} ms untraced, {float(np.mean(sums['num_steps'])):.0f} step attempts per lane",
        file=out,
    )
    rows = [{"kernel": k, "ms_per_call": v / 1e3 / args.calls, "runs_per_call": count[k] / args.calls} for k, v in total.most_common(args.top)]
    for r in rows:
        print(f"{r['ms_per_call']:9.2f} ms {r['runs_per_call']:7.0f} x  {r['kernel'][:100]}", file=out)
    by_source = _by_source(fn.as_text(), total, args.calls)
    kernel_ms = sum(by_source.values())
    solve_share = sum(v for k, v in by_source.items() if k.startswith("wecjax/fused/")) / kernel_ms
    print(f"kernel time by source ({kernel_ms:.1f} ms a call; the fused solve {100 * solve_share:.1f} %):", file=out)
    for k, v in list(by_source.items())[: args.top]:
        print(f"{v:9.2f} ms  {k}", file=out)
    steps = np.asarray(sums["num_steps"])
    groups, lanes = solver.batching.groups(len(steps))
    padded = np.concatenate([steps, np.full(groups * lanes - len(steps), steps[-1])]).reshape(groups, lanes)  # the last group filled as the solver fills it
    lockstep = float(padded.sum() / (padded.max(axis=1).sum() * lanes))
    us_per_step = wall / steps.sum() * 1e6
    print(f"lockstep efficiency {lockstep:.3f} ({groups} groups of {lanes} lanes), {us_per_step:.2f} us per lane step attempt", file=out)
    record = {
        "settings": vars(args),
        "first_call_s": first,
        "wall_s": wall,
        "mean_steps": float(np.mean(sums["num_steps"])),
        "steps_per_lane": steps.tolist(),
        "lockstep_efficiency": lockstep,
        "us_per_lane_step": us_per_step,
        "kernels": rows,
        "fused_solve_share": solve_share,
        "by_source": [{"source": k, "ms_per_call": v} for k, v in by_source.items()],
        "cpu_model": hz.cpu_model(),
    }
    if args.record is not None:
        print(f"record: {hz.write_record('profile_ensemble', record, args.record)}", file=out)
    if args.json:
        print(json.dumps(record, indent=1))


def _by_source(hlo: str, total: collections.Counter, calls: int) -> dict:
    """The traced kernels' time [ms per call] by the innermost wecjax function each instruction
    was traced from ("file:function", "?" where the program does not say), largest first."""

    def table(name: str, pattern: str) -> dict:
        start = hlo.find(f"\n{name}\n")
        if start < 0:
            return {}
        section = hlo[start + len(name) + 2 :].split("\n\n", 1)[0]
        return {m[0]: m[1:] for m in re.findall(pattern, section)}

    files = {k: v[0] for k, v in table("FileNames", r'(?m)^(\d+) "([^"]+)"').items()}
    names = {k: v[0] for k, v in table("FunctionNames", r'(?m)^(\d+) "([^"]+)"').items()}
    locations = table("FileLocations", r"(?m)^(\d+) \{file_name_id=(\d+) function_name_id=(\d+)")
    frames = table("StackFrames", r"(?m)^(\d+) \{file_location_id=(\d+) parent_frame_id=(\d+)")
    frame_of = dict(re.findall(r"(?m)^\s*(?:ROOT )?%([\w.\-]+) = [^\n]*stack_frame_id=(\d+)", hlo))

    def source(kernel: str) -> str:
        frame, seen = frame_of.get(kernel), set()
        while frame in frames and frame not in seen:
            seen.add(frame)
            location, parent = frames[frame]
            file_id, name_id = locations.get(location, ("", ""))
            path = files.get(file_id, "")
            if "wecjax/" in path and "/site-packages/" not in path:
                return f"wecjax/{path.rsplit('wecjax/', 1)[1]}:{names.get(name_id, '?')}"
            frame = parent
        return "?"

    out = collections.Counter()
    for kernel, us in total.items():
        if not kernel.startswith("while."):
            out[source(kernel)] += us / 1e3 / calls
    return dict(out.most_common())


if __name__ == "__main__":
    main()
