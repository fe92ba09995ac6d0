"""Time to trace (``lower``) and to compile the suite's and the command's largest programs, for
this checkout and, with ``--baseline``, another (e.g. the commit before a change, checked out with
``git worktree add /tmp/old <commit>``), each program in a fresh process pinned to one CPU.

Most of the test suite's time, and the start-up of ``wecjax run`` and ``wecjax optimise``, is
JAX tracing and XLA compiling these programs, not running them. The programs:

- ``simulate_grad``: ``jax.grad`` of an objective of a 2-member ``vmap`` of ``wecjax.simulate``
  (4 s, the default ReplayAdjoint), as in ``tests/test_simulate.py``.
- ``design_reverse``: the design gradient through the diffrax solves (reverse mode, 2 x 20 s),
  as ``tests/test_design.py``'s reference gradient.
- ``design_fused_forward``, ``design_fused_reverse``: the same gradient by forward mode and by
  reverse mode (the discrete adjoint) through the fused solver.
- ``ensemble``: the fused wear statistics of ``wecjax run`` (8 realizations, at 1e-6).
- ``optimiser_forward``, ``optimiser_reverse``: the design gradient of ``wecjax optimise`` (and
  of ``gradient.py``'s ``fused-plain-kernel`` and ``fused-plain-reverse``): 4 x 300 s, forward or
  reverse mode, with the loop-kernel request (``wecjax.batched.request_loop_kernels``) as the
  command makes it.

``--variant-flags FLAGS`` times every program once more in this checkout with FLAGS added to
``XLA_FLAGS`` (e.g. ``--xla_backend_optimization_level=2``, or backend options such as
``--xla_backend_extra_options=xla_cpu_disable_loop_unrolling``, which the loop-kernel request
joins), for an A/B of compiler settings.

Each child prints its lower and compile seconds, the first call's run and a checksum of the
outputs (equal between checkouts when a change leaves the compiled program's arithmetic alone).

``--unpinned-too`` times every program once more in this checkout without pinning, free to use
every core as ``wecjax optimise`` is (XLA compiles a program's kernels on several threads).

``--calls N`` times N calls of each compiled program after the first (the fastest is printed), and
``--rounds R`` repeats the whole comparison R times, alternating the checkouts.

    python benchmarks/trace_time.py [--baseline /tmp/old] [--variant-flags FLAGS] [--unpinned-too] [--programs ...] [--calls N] [--rounds R] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
PROGRAMS = ("simulate_grad", "design_reverse", "design_fused_forward", "design_fused_reverse", "ensemble", "optimiser_forward", "optimiser_reverse")

CHILD = r"""
import json, sys, time
name = sys.argv[1]
if name.startswith("optimiser"):
    from wecjax import batched
    assert batched.request_loop_kernels()  # as the command does, before JAX starts
import jax
jax.config.update("jax_enable_x64", True)
import equinox as eqx
import jax.numpy as jnp
import numpy as np
import wecjax
from wecjax import design as dz, montecarlo as mc
from wecjax.batched import FusedSolver
from wecjax.study import fused_solver
params = wecjax.reference_config()
if name == "simulate_grad":
    t1 = 4.0
    sea = lambda hs: wecjax.sea_excitation(jax.random.PRNGKey(0), wecjax.SeaState(hs, 9.5), params.body, t1)
    excs = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), sea(1.0), sea(4.25))
    def total(rg):
        p = eqx.tree_at(lambda q: q.motor.generator_damping, params, rg)
        return jnp.sum(jax.vmap(lambda e: jnp.mean(wecjax.simulate(p, e, t1=t1, save_dt=0.25).state("X") ** 2))(excs))
    fn, args = jax.jit(jax.value_and_grad(total)), (float(params.motor.generator_damping),)
elif name.startswith("design"):
    st = mc.StreamSettings(duration=20.0, t_start=5.0, chunk=10.0, soft_width=0.05, rtol=1e-7, atol=1e-7)
    obj = dz.WearObjective(sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=np.linspace(-1.5, 1.5, 31),
                           settings=st, power_target=1e5)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    solver = {"design_fused_forward": FusedSolver(), "design_fused_reverse": FusedSolver(differentiation="reverse")}.get(name)
    fn, args = eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, params, solver=solver)), (dz.Design.of(params),)
elif name.startswith("optimiser"):
    sys.path.insert(0, "benchmarks")
    from _harness import design_objective, gradient_solver
    assert batched.loop_kernels_active()
    solver = gradient_solver("fused-plain-reverse" if name == "optimiser_reverse" else "fused-plain-kernel")
    obj = design_objective(params, 300.0)
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    fn, args = eqx.filter_jit(lambda d: dz.value_and_grad(d, keys, obj, params, solver=solver)), (dz.Design.of(params),)
else:
    sea = wecjax.SeaState(4.25, 9.5)
    settings = mc.StreamSettings(duration=100.0, t_start=20.0, chunk=50.0, rtol=1e-6, atol=1e-6)
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    levels = mc.default_levels(params, 0.05)
    solver = fused_solver("compressible", 1e-6)
    fn = jax.jit(lambda p, k: mc.ensemble_statistics(p, sea, k, levels, settings=settings, solver=solver))
    args = (params, keys)
t = time.perf_counter(); lowered = fn.lower(*args); lower = time.perf_counter() - t
t = time.perf_counter(); compiled = lowered.compile(); comp = time.perf_counter() - t
t = time.perf_counter(); out = jax.block_until_ready(compiled(*args)); run = time.perf_counter() - t
calls = []
for _ in range(int(sys.argv[2])):
    t = time.perf_counter(); jax.block_until_ready(compiled(*args)); calls.append(time.perf_counter() - t)
leaves = [np.asarray(x, dtype=float) for x in jax.tree_util.tree_leaves(out)]
checksum = float(sum(np.nansum(np.abs(x)) for x in leaves))
print(json.dumps({"wecjax": wecjax.__file__, "program": name, "lower_s": lower, "compile_s": comp, "run_s": run,
                  "calls_s": calls, "checksum": checksum}))
"""


def child(tree: Path, program: str, cpu: int | None, flags: str = "", calls: int = 0) -> dict:
    env = dict(os.environ, PYTHONPATH=f"{tree}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    if flags:
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {flags}".strip()
    cmd = [sys.executable, "-c", CHILD, program, str(calls)]
    if cpu is not None:
        cmd = ["taskset", "-c", str(cpu), *cmd]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tree)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    row = json.loads(out.stdout.strip().splitlines()[-1])
    if not row["wecjax"].startswith(str(tree)):
        raise RuntimeError(f"{tree}: imported {row['wecjax']}")
    return row


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", type=Path, help="another checkout to time the same programs in")
    ap.add_argument("--variant-flags", default="", help="time every program again in this checkout with these XLA_FLAGS added")
    ap.add_argument("--programs", nargs="+", choices=PROGRAMS, default=list(PROGRAMS))
    ap.add_argument("--cpu", type=int, default=1, help="CPU to pin each child to (-1: none)")
    ap.add_argument("--unpinned-too", action="store_true", help="time every program again in this checkout, not pinned")
    ap.add_argument("--calls", type=int, default=0, help="calls of each compiled program after the first, timed (the fastest is printed)")
    ap.add_argument("--rounds", type=int, default=1, help="times to repeat the whole A/B (each a fresh process per program)")
    ap.add_argument("--json", action="store_true", help="print the record as JSON at the end")
    a = ap.parse_args(argv)
    cpu = None if a.cpu < 0 else a.cpu
    runs = {"this": (HERE, "", cpu)}
    if a.variant_flags:
        runs["variant"] = (HERE, a.variant_flags, cpu)
    if a.baseline:
        runs["baseline"] = (a.baseline.resolve(), "", cpu)
    if a.unpinned_too:
        runs["unpinned"] = (HERE, "", None)
    rows = []
    for program in [p for _ in range(a.rounds) for p in a.programs]:
        for label, (tree, flags, pin) in runs.items():
            row = child(tree, program, pin, flags, a.calls) | {"checkout": label, "extra_xla_flags": flags, "cpu": pin}
            rows.append(row)
            fastest = f"  fastest of {a.calls} calls {min(row['calls_s']):6.3f} s" if a.calls else ""
            print(
                f"{program:22s} {label:8s} lower {row['lower_s']:6.1f} s  compile {row['compile_s']:6.1f} s  "
                f"first run {row['run_s']:6.2f} s  (in all {row['lower_s'] + row['compile_s'] + row['run_s']:5.1f} s){fastest}  checksum {row['checksum']:.15e}",
                flush=True,
            )
        this = rows[-len(runs)]
        for other in rows[len(rows) - len(runs) + 1 :]:
            print(
                f"{'':22s} this / {other['checkout']}: lower {this['lower_s'] / other['lower_s']:.2f}x, "
                f"compile {this['compile_s'] / other['compile_s']:.2f}x, outputs "
                f"{'equal' if this['checksum'] == other['checksum'] else 'differ'}",
                flush=True,
            )
    record = {"rows": rows, "cpu": a.cpu, "variant_flags": a.variant_flags, "unpinned_too": a.unpinned_too, "calls": a.calls, "rounds": a.rounds}
    if a.json:
        print(json.dumps(record))
    return record


if __name__ == "__main__":
    main()
