"""Where does a wecjax solve spend its time? A breakdown of one step.

For an ensemble of ``--realizations`` x ``--duration`` s (reference machine, Hs = 4.25 m, one
diffrax solve per realization as in ``wecjax.simulate``, vmapped and jitted), this measures:

* the whole solve, default settings (Kvaerno3, PID, saves every 0.01 s, end-stop event), and
  the same without the dense saves (only t1 saved) and without the event: the cost of
  saving and of event detection;
* the wall time per (batched) step, from the step count;
* in isolation, vmapped over the same batch and repeated ``--reps`` times in a compiled
  loop: one right-hand-side evaluation, one Jacobian (jax.jacfwd), one LU factorisation and
  one LU solve of the 13 x 13 system, and one excitation lookup.

From the counts per step (Kvaerno3 with diffrax's VeryChord Newton: one Jacobian and one LU
per step; per implicit stage one rhs and one LU solve per Newton iteration) the script
estimates what fraction of a step each component takes; the rest is control flow (the
while loop, step-size control, dense output, masking under vmap).

    python benchmarks/profile_step.py [--realizations 16] [--duration 200] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import wecjax  # noqa: E402
from wecjax.model import Compressible  # noqa: E402
from wecjax.simulate import _solve  # noqa: E402


def timed(fn, *args, repeats=2):
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best, out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=16)
    p.add_argument("--duration", type=float, default=200.0)
    p.add_argument("--reps", type=int, default=2000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    params = wecjax.reference_config()
    model = Compressible()
    sea = wecjax.SeaState(4.25, 9.5)
    n, T = args.realizations, args.duration
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    excs = jax.vmap(wecjax.sea_excitation, in_axes=(0, None, None, None))(keys, sea, params.body, T)
    y0 = model.initial_state(params)
    controller = diffrax.PIDController(rtol=1e-6, atol=1e-6, pcoeff=0.2, icoeff=0.4)
    dense = jnp.linspace(0.0, T, int(round(T / 0.01)) + 1)
    ends = jnp.array([0.0, T])

    def ensemble(ts, event):
        return eqx.filter_jit(
            jax.vmap(
                lambda e: _solve(model, params, e, y0, ts, diffrax.Kvaerno3(), controller, diffrax.RecursiveCheckpointAdjoint(), 1_000_000, event)[2][
                    "num_steps"
                ]
            )
        )

    rows = {}
    for name, ts, event in (("default", dense, True), ("no dense saves", ends, True), ("no saves, no event", ends, False)):
        wall, steps = timed(ensemble(ts, event), excs, repeats=1)
        rows[name] = {"wall_s": wall, "steps_mean": float(np.mean(steps)), "steps_max": int(np.max(steps))}
        print(
            f"{name:20s}: {wall:7.2f} s, steps per realization mean {np.mean(steps):.0f}, max {np.max(steps)} "
            f"(a batched loop runs max: {np.max(steps) / np.mean(steps):.2f}x the mean); "
            f"{1e6 * wall / np.max(steps):.1f} us per batched step",
            file=log,
            flush=True,
        )
    step_us = 1e6 * rows["default"]["wall_s"] / rows["default"]["steps_max"]

    scale = model.state_scale(params)
    rng = np.random.default_rng(0)
    ys = jnp.asarray(y0 / scale * (1 + 0.01 * rng.standard_normal((n, y0.shape[0]))))
    t_s = jnp.asarray(rng.uniform(1.0, T - 1.0, n))

    def f(t, u, e):
        return model.rhs(t, u * scale, (params, e)) / scale

    def loop(body):
        """reps calls of body, each depending on the last (so none is hoisted), vmapped."""

        def one(y, t, e):
            def it(i, acc):
                return acc + 1e-30 * jnp.sum(body(t + 1e-12 * acc, y, e))

            return jax.lax.fori_loop(0, args.reps, it, jnp.zeros(()))

        return eqx.filter_jit(jax.vmap(one))

    jac = jax.jacfwd(f, argnums=1)
    lu = lambda t, y, e: jax.scipy.linalg.lu_factor(jnp.eye(y.shape[0]) - 0.1 * jac(t, y, e))[0]  # noqa: E731

    def lu_solve(t, y, e):
        m = jnp.eye(y.shape[0]) * (2.0 + 1e-3 * t) + 0.01 * jnp.outer(y, y)
        return jnp.linalg.solve(m, y)

    comps = {
        "rhs": f,
        "jacobian (jacfwd)": jac,
        "jacobian + LU factorisation": lu,
        "dense solve (LU + triangular solves)": lu_solve,
        "excitation lookup": lambda t, y, e: jnp.full(y.shape, e(t)),
    }
    per = {}
    for name, body in comps.items():
        wall, _ = timed(loop(body), ys, t_s, excs, repeats=1)
        per[name] = 1e6 * wall / args.reps
        print(f"  {name:38s}: {per[name]:7.2f} us per batched call ({n} lanes)", file=log, flush=True)
    # Kvaerno3 + VeryChord: per step 1 Jacobian + LU; 3 implicit stages x ~2 Newton iterations
    # of (rhs + solve), plus the error estimate. An upper-bound-ish count:
    est = per["jacobian + LU factorisation"] + 6 * (per["rhs"] + per["dense solve (LU + triangular solves)"] / 2)
    print(
        f"per batched step {step_us:.1f} us; linear algebra and rhs, counted as 1 (Jacobian + LU) + 6 (rhs + solve): "
        f"~{est:.1f} us ({est / step_us:.0%}); the rest is control flow, dense output and masking",
        file=log,
    )
    if args.json:
        print(json.dumps({"solves": rows, "per_batched_step_us": step_us, "components_us": per, "estimated_algebra_fraction": est / step_us}, indent=1))


if __name__ == "__main__":
    main()
