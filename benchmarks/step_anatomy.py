"""Where do the steps of one realization go? Step sizes against the check valves' states.

Integrates one reference-case realization (compressible machine, Hs = 4.25 m, Tp = 9.5 s, from
rest) with diffrax Kvaerno3 and the PID controller of the fused solver (rtol = atol = ``--tol``
on the scaled states, steps capped at 0.07 s as the fused solver's 8 samples per step cap
them), saving every accepted step, or (``--solver fused``) with the fused solver itself
(``FusedSolver()``, its valve-aware Newton iteration included, or with ``--fused-name`` a fused
solver of ``_harness.make_solver``, such as "fused" for ``wecjax run``'s at ``--tol``, with the
loop-kernel request made first; ``integrate_batch``'s ``trace_steps``), and classifies the steps after ``--t-start`` by which check
valves are open (A1: A to HP, A2: LP to A, B1: B to HP, B2: LP to B; open where the pressure
drop in the flow direction is positive) and by their distance to the nearest valve switch.

    python benchmarks/step_anatomy.py [--tol 1e-3] [--duration 200] [--t-start 100] [--solver diffrax|fused]
        [--fused-name fused] [--json]
"""

import argparse
import json
import pathlib
import sys

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import wecjax  # noqa: E402
from wecjax.model import Compressible  # noqa: E402
from wecjax.simulate import sea_excitation  # noqa: E402

VALVES = ("A1", "A2", "B1", "B2")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tol", type=float, default=1e-3)
    p.add_argument("--duration", type=float, default=200.0)
    p.add_argument("--t-start", type=float, default=100.0)
    p.add_argument("--window", type=float, default=0.05, help="a step this close to a switch [s] counts as near it")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--solver", choices=("diffrax", "fused"), default="diffrax")
    p.add_argument("--fused-name", default=None, help="with --solver fused: a _harness.make_solver name instead of FusedSolver()")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if args.fused_name is not None:
        from wecjax import batched

        if args.solver != "fused":
            sys.exit("--fused-name needs --solver fused")
        if not batched.request_loop_kernels():  # as throughput.py: fused_solver's loose settings need them
            sys.exit("request_loop_kernels needs a process whose JAX backend has not started")
    if not 0 <= args.t_start < args.duration or args.tol <= 0:
        sys.exit("need 0 <= t-start < duration and tol > 0")
    log = sys.stderr if args.json else sys.stdout
    params, model = wecjax.reference_config(), Compressible()
    scale = model.state_scale(params)
    exc = sea_excitation(jax.random.PRNGKey(args.seed), wecjax.SeaState(4.25, 9.5), params.body, args.duration + 1.0)

    def rhs(t, u, _):
        return model.rhs(t, u * scale, (params, exc)) / scale

    u0 = model.initial_state(params) / scale
    if args.solver == "diffrax":
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rhs),
            diffrax.Kvaerno3(),
            0.0,
            args.duration,
            1e-4,
            u0,
            stepsize_controller=diffrax.PIDController(rtol=args.tol, atol=args.tol, pcoeff=0.2, icoeff=0.4, dtmax=0.07),
            saveat=diffrax.SaveAt(steps=True),
            max_steps=2_000_000,
        )
        n, rejected = int(sol.stats["num_accepted_steps"]), int(sol.stats["num_rejected_steps"])
        ts, us = sol.ts[:n], sol.ys[:n]
    else:
        from wecjax import batched
        from wecjax import montecarlo as mc
        from wecjax.simulate import _cylinder_end_reached

        low_rank, switches, _, support = mc._scaled_low_rank(model, params, scale)
        if args.fused_name is None:
            integrator = batched.FusedSolver()
        else:
            sys.path.insert(0, str(pathlib.Path(__file__).parent))
            import _harness

            integrator = _harness.make_solver(args.fused_name, args.tol)
        n_samples = int(round(args.duration / 0.01))
        sol = batched.integrate_batch(
            rhs,
            jnp.zeros((1,)),
            u0[None],
            0.0,
            0.01,
            n_samples,
            integrator,
            rtol=args.tol,
            atol=args.tol,
            event=lambda u, _: _cylinder_end_reached(None, u * scale, (params, exc)),
            max_steps=2_000_000,
            low_rank_jacobian=low_rank,
            low_rank_switches=switches,
            low_rank_support=support,
            trace_steps=200_000,
        )
        if int(sol.status[0]) != batched.DONE:
            sys.exit(f"the fused solve did not finish (status {int(sol.status[0])})")
        n, rejected = int(sol.num_steps[0] - sol.num_rejected[0]), int(sol.num_rejected[0])
        if n > sol.step_t.shape[1]:
            sys.exit("more accepted steps than traced; raise trace_steps")
        ts, us = sol.step_t[0, :n], sol.step_u[0, :n]
    ts = np.asarray(ts)
    ys = np.asarray(us) * np.asarray(scale)
    h = np.diff(np.concatenate([[0.0], ts]))
    p_a, p_b, p_hp, p_lp = (np.asarray(x) for x in jax.vmap(lambda y: _pressures(model, y, params))(ys))
    drops = np.stack([p_a - p_hp, p_lp - p_a, p_b - p_hp, p_lp - p_b], axis=1)
    code = (drops > 0) @ (1 << np.arange(4))
    sel = ts > args.t_start
    switch = np.concatenate([[False], code[1:] != code[:-1]])
    near = np.zeros(n, bool)
    for t_sw in ts[switch & sel]:
        near |= np.abs(ts - t_sw) < args.window
    near &= sel
    states = []
    for c in np.unique(code[sel]):
        m = sel & (code == c)
        states.append(
            {
                "open": [v for i, v in enumerate(VALVES) if c >> i & 1],
                "steps": int(m.sum()),
                "time_s": float(h[m].sum()),
                "mean_h_s": float(h[m].mean()),
                "median_h_s": float(np.median(h[m])),
            }
        )
    out = {
        "solver": args.solver if args.fused_name is None else args.fused_name,
        "tol": args.tol,
        "duration_s": args.duration,
        "t_start_s": args.t_start,
        "accepted_steps": n,
        "rejected_steps": rejected,
        "steps_after_t_start": int(sel.sum()),
        "switches_after_t_start": int((switch & sel).sum()),
        "steps_near_switches": int(near.sum()),
        "time_near_switches_s": float(h[near].sum()),
        "fraction_at_step_cap": float((h[sel] > 0.069).mean()),
        "h_quantiles_s": dict(zip(("5%", "25%", "50%", "75%", "95%"), np.quantile(h[sel], [0.05, 0.25, 0.5, 0.75, 0.95]).tolist())),
        "by_open_valves": states,
    }
    span = args.duration - args.t_start
    print(
        f"tol {args.tol:g}: {out['steps_after_t_start']} steps in {span:g} s ({n} accepted and {out['rejected_steps']} rejected "
        f"over the whole run); {out['switches_after_t_start']} valve switches; {out['steps_near_switches']} steps "
        f"({out['steps_near_switches'] / max(out['steps_after_t_start'], 1):.0%}) within {args.window:g} s of a switch, "
        f"covering {out['time_near_switches_s']:.1f} s; {out['fraction_at_step_cap']:.0%} of the steps at the 0.07 s cap",
        file=log,
    )
    for st in states:
        print(
            f"  open {'+'.join(st['open']) or 'none'}: {st['steps']} steps over {st['time_s']:.1f} s, mean h "
            f"{st['mean_h_s']:.2e} s, median {st['median_h_s']:.2e} s",
            file=log,
        )
    if args.json:
        print(json.dumps(out, indent=1))


def _pressures(model, y, params):
    from wecjax import pto

    names = model.state_names(params)
    p_a, p_b = y[names.index("P_A")], y[names.index("P_B")]
    return (p_a, p_b, pto.accumulator_pressure(y[names.index("Q_HP")], params.hp), pto.accumulator_pressure(y[names.index("Q_LP")], params.lp))


if __name__ == "__main__":
    main()
