"""Where does a step of the fused ensemble integrator (``wecjax.batched``) spend its time?

For one batch of ``--batch`` lanes (reference machine, Hs = 4.25 m, from rest, ``--duration``
s) this measures the whole fused solve (``integrate_batch``; ``--method``, default Kvaerno4 with
the valve-aware Newton iteration, as ``wecjax run`` integrates the compressible model) and its
wall time per loop iteration (one step attempt of every lane), then times in isolation, with
the same batch and layout, each piece a step is made of, repeated ``--reps`` times in a
compiled loop:

* one right-hand-side evaluation (excitation lookup included);
* the value, df/dt and the Jacobian (one forward-mode pass with a tangent along t and one
  along each state whose Jacobian column is not constant: 7 + 1 of the 13 + 1 here);
* the batch-last Gauss-Jordan inverse of the 13 x 13 Newton matrix;
* one mat-vec with the inverse (a linear solve);
* the scatter of up to ``max_samples_per_step`` samples into the sample buffer;
* with the valve-aware iteration: the valve slopes (every Newton iteration), the low-rank
  factors (once per step) and the Sherman-Morrison correction (every iteration).

A step takes one Jacobian pass (at the new point, shared by the dense output and the next
step), one inverse, and per implicit stage (3 for Kvaerno3, 4 for Kvaerno4)
``newton_iterations`` rhs evaluations and mat-vecs (and slopes and corrections). The script prints each component's estimated share of an iteration; the rest is
element-wise work (predictors, norms, the error estimate, dense output, step-size control)
and loop overhead.

    python benchmarks/profile_fused.py [--batch 64] [--duration 50] [--method kvaerno4] [--no-low-rank] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from types import SimpleNamespace

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import wecjax  # noqa: E402
from wecjax import batched  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402
from wecjax.model import Compressible  # noqa: E402
from wecjax.simulate import _cylinder_end_reached, sea_excitation  # noqa: E402


def loop_time(step, x0, reps):
    f = jax.jit(lambda x: jax.lax.fori_loop(0, reps, lambda i, x: step(x), x))
    jax.block_until_ready(f(x0))
    t0 = time.perf_counter()
    jax.block_until_ready(f(x0))
    return (time.perf_counter() - t0) / reps


def fused_case(batch: int, duration: float, tol: float, solver: batched.FusedSolver, dt: float = 0.01, **options):
    """One fused solve of ``batch`` reference-machine lanes (Hs = 4.25 m, from rest, ``duration`` s)
    as the study runs it: scaled states, the cylinder-end event and, when the solver asks for it,
    the hooks it asks for (``wecjax.montecarlo._fused_hooks``: the valve-aware iteration's, the
    radiation block, the hand-formed Jacobian); ``options`` go to ``integrate_batch`` (pcoeff,
    icoeff, max_steps, or a hook replaced). Returns the pieces and the jitted ``solve(u0, exc)``."""
    params, model = wecjax.reference_config(), Compressible()
    sea = wecjax.SeaState(4.25, 9.5)
    scale = model.state_scale(params)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    exc = jax.vmap(lambda k: sea_excitation(k, sea, params.body, duration + 1.0))(keys)

    def rhs(t, u, e):
        return model.rhs(t, u * scale, (params, e)) / scale

    def event(u, e):
        return _cylinder_end_reached(None, u * scale, (params, e))

    u0 = jnp.broadcast_to(model.initial_state(params) / scale, (batch, scale.shape[0]))
    kw = {**mc._fused_hooks(model, params, scale, solver), **options}
    solve = jax.jit(lambda u, e: batched.integrate_batch(rhs, e, u, 0.0, dt, int(round(duration / dt)), solver, rtol=tol, atol=tol, event=event, **kw))
    return SimpleNamespace(
        exc=exc,
        rhs=rhs,
        u0=u0,
        low_rank=kw["low_rank_jacobian"],
        switches=kw["low_rank_switches"],
        support=kw["low_rank_support"],
        solve=solve,
        linear_block=kw["linear_block"],
    )


def timed_solve(case, repeats: int = 1):
    """The case's solve, called once to compile, then timed ``repeats`` times: (solution, the
    fastest wall [s])."""
    jax.block_until_ready(case.solve(case.u0, case.exc))
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = jax.block_until_ready(case.solve(case.u0, case.exc))
        walls.append(time.perf_counter() - t0)
    return sol, min(walls)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--duration", type=float, default=50.0)
    p.add_argument("--tol", type=float, default=1e-4)
    p.add_argument("--reps", type=int, default=2000)
    p.add_argument("--method", default="kvaerno4", help="FusedSolver method (kvaerno3, kvaerno4)")
    p.add_argument("--no-low-rank", action="store_true", help="without the valve-aware Newton iteration")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    B, T, dt = args.batch, args.duration, 0.01
    solver = batched.FusedSolver(method=args.method, low_rank_newton=not args.no_low_rank)
    stages = len(batched._ESDIRK[args.method][0].b_sol) - 1
    case = fused_case(B, T, args.tol, solver, dt)
    exc, rhs, u0, low_rank, switches = case.exc, case.rhs, case.u0, case.low_rank, case.switches
    sol, wall = timed_solve(case)
    iters = int(np.max(sol.num_steps))
    per_iter = wall / iters
    print(
        f"fused solve: {B} lanes x {T:g} s at tol {args.tol:g}: {wall:.2f} s, {iters} iterations "
        f"(mean lane {np.mean(sol.num_steps):.0f} steps, {np.mean(sol.num_rejected):.0f} rejected), "
        f"{per_iter * 1e6:.1f} us per iteration, {per_iter / B * 1e6:.2f} us per lane-step",
        file=log,
    )

    # Components, batch-last as inside the loop: vectors (n, B), the Jacobian (n, n, B).
    ut = jnp.asarray(u0.T) * (1 + 0.01 * jax.random.normal(jax.random.PRNGKey(1), u0.T.shape))
    ts = jnp.full((B,), 10.0)
    f_b = jax.vmap(rhs, in_axes=(0, 1, 0), out_axes=1)
    fj_b = jax.vmap(batched.jacobian_pass(rhs, ut.shape[0], case.linear_block), in_axes=(0, 1, 0), out_axes=(1, (1, 2)))
    _, (_, jac) = fj_b(ts, ut, exc)
    n = ut.shape[0]
    m = jnp.eye(n)[:, :, None] - 1e-3 * jac
    inv = batched.inverse(m)
    buf = jnp.zeros((B, int(round(T / dt)) + 1, n))
    k = solver.max_samples_per_step
    idx = jnp.broadcast_to(jnp.arange(k), (B, k))
    vals = jnp.ones((B, k, n))
    lane = jnp.arange(B)[:, None]
    parts = {
        "rhs": loop_time(lambda u: u + 1e-12 * f_b(ts, u, exc), ut, args.reps),
        "value + Jacobian": loop_time(lambda u: u + 1e-12 * jnp.sum(fj_b(ts, u, exc)[1][1], axis=1), ut, args.reps),
        "inverse": loop_time(lambda w: w + 1e-12 * batched.inverse(w), m, args.reps),
        "mat-vec (a solve)": loop_time(lambda u: batched.matvec(inv, u), ut, args.reps),
        "sample scatter": loop_time(lambda c: (c[0].at[lane, c[1]].set(vals, mode="drop"), (c[1] + 1) % buf.shape[1]), (buf, idx), args.reps),
    }
    iterations = stages * solver.newton_iterations
    per_step_counts = {"rhs": iterations, "value + Jacobian": 1, "inverse": 1, "mat-vec (a solve)": iterations, "sample scatter": 1}
    if low_rank is not None:
        # As in batched.esdirk_stages: the factors and M a once per step (over the valves' support,
        # with the matrix lanes first); slopes and the correction per iteration.
        lr_b = jax.vmap(lambda u: low_rank(u, None), in_axes=1, out_axes=(1, 2, 2))
        kappa_b = jax.vmap(lambda u: switches(u, None), in_axes=1, out_axes=1)
        kappa0, lr_a, lr_bv = lr_b(ut)
        inv_lanes = batched._lanes_first(inv)
        m_a = batched._inverse_times_low_rank(inv_lanes, lr_a, case.support)
        b_m_a = batched._low_rank_dot(lr_bv, m_a, case.support)
        dk = kappa0 * 1e-3

        def factors(u):
            _, a, b = lr_b(u)
            return u + 1e-12 * jnp.sum(batched._inverse_times_low_rank(inv_lanes, a, case.support) + b, axis=1)

        def correction(dz):
            bt = batched._low_rank_dot(lr_bv, dz, case.support)
            return dz + 1e-12 * jnp.einsum("ikb,kb->ib", m_a, dk * bt / (1.0 - b_m_a * dk))

        def slopes_and_drops(u):
            kappa, drops = kappa_b(u)
            return u + 1e-12 * (jnp.sum(kappa) + jnp.sum(drops))

        parts["valve slopes"] = loop_time(slopes_and_drops, ut, args.reps)
        parts["low-rank factors and M a"] = loop_time(factors, ut, args.reps)
        parts["Sherman-Morrison correction"] = loop_time(correction, ut, args.reps)
        per_step_counts.update({"valve slopes": iterations, "low-rank factors and M a": 1, "Sherman-Morrison correction": iterations})
    shares = {}
    for name, t in parts.items():
        c = per_step_counts[name]
        shares[name] = c * t / per_iter
        print(f"  {name:20s} {t * 1e6:8.2f} us per call x {c:2d} per step = {100 * shares[name]:5.1f} % of an iteration", file=log)
    rest = 1 - sum(shares.values())
    print(f"  rest (element-wise work, control, loop) {100 * rest:5.1f} %", file=log)
    if args.json:
        print(
            json.dumps(
                {
                    "batch": B,
                    "duration_s": T,
                    "tol": args.tol,
                    "method": args.method,
                    "low_rank_newton": solver.low_rank_newton,
                    "wall_s": wall,
                    "iterations": iters,
                    "mean_steps": float(np.mean(sol.num_steps)),
                    "mean_rejected": float(np.mean(sol.num_rejected)),
                    "us_per_iteration": per_iter * 1e6,
                    "us_per_lane_step": per_iter / B * 1e6,
                    "components_us": {k: v * 1e6 for k, v in parts.items()},
                    "per_step_counts": per_step_counts,
                    "shares": shares,
                    "rest_share": rest,
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
