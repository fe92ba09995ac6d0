"""Why the fused Kvaerno4 is not used for the incompressible model: its steps stall at the stick band.

Part 1: the incompressible model (reference machine, Hs = 4.25 m) over ``--realizations`` x
``--duration`` s, with the fused Kvaerno3 and Kvaerno4 at each ``--tolerances`` value: how many
realizations fail, and the mean step attempts.

Part 2: one realization (PRNGKey(``--seed``)) with Kvaerno4 at ``--probe-tol``, traced
(``integrate_batch(..., trace_steps=N)``): where it stops, the last accepted steps (time, V, h),
and dV/dt just outside and just inside the band edge |V| = stick_velocity at the last state.

    python benchmarks/stick_band.py [--realizations 4] [--duration 600] [--tolerances 1e-6 1e-7] [--json]
"""

import argparse
import json
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import wecjax  # noqa: E402
from wecjax import batched  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402
from wecjax.model import Incompressible  # noqa: E402
from wecjax.simulate import sea_excitation  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=600.0)
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-6, 1e-7])
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--probe-tol", type=float, default=1e-7)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    params, model = wecjax.reference_config(), Incompressible()
    sea = wecjax.SeaState(4.25, 9.5)
    levels = mc.default_levels(params, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.realizations)
    out = {"realizations": args.realizations, "duration_s": args.duration, "runs": []}
    for method in ("kvaerno3", "kvaerno4"):
        for tol in args.tolerances:
            st = mc.StreamSettings(
                duration=args.duration, t_start=min(100.0, args.duration / 3), rtol=tol, atol=tol, soft_width=None, max_steps_per_chunk=400_000
            )
            s = jax.device_get(mc.ensemble_statistics(params, sea, keys, levels, model=model, settings=st, solver=batched.FusedSolver(method=method)))
            row = {"method": method, "tol": tol, "failed": int(np.sum(s.result != 0)), "mean_steps": float(np.mean(s.num_steps))}
            out["runs"].append(row)
            print(
                f"{method} at {tol:g}: {row['failed']} of {args.realizations} failed, {row['mean_steps']:.0f} step attempts per realization",
                file=log,
                flush=True,
            )

    # Part 2: where Kvaerno4 stops.
    scale = model.state_scale(params)
    exc = sea_excitation(jax.random.PRNGKey(args.seed), sea, params.body, args.duration + 1.0)

    def rhs(t, u, _):
        return model.rhs(t, u * scale, (params, exc)) / scale

    sol = batched.integrate_batch(
        rhs,
        jnp.zeros((1,)),
        (model.initial_state(params) / scale)[None],
        0.0,
        0.01,
        int(round(args.duration / 0.01)),
        batched.FusedSolver(method="kvaerno4"),
        rtol=args.probe_tol,
        atol=args.probe_tol,
        trace_steps=400_000,
        max_steps=400_000,
    )
    n = int(sol.num_steps[0] - sol.num_rejected[0])
    t, u = np.asarray(sol.step_t[0, :n]), np.asarray(sol.step_u[0, :n])
    v = u[:, 1] * float(scale[1])
    probe = {"status": int(sol.status[0]), "t_last": float(t[-1]), "last_V": v[-8:].tolist(), "last_h": np.diff(t[-9:]).tolist()}
    print(f"Kvaerno4 at {args.probe_tol:g}, one realization: status {probe['status']} (1 done, 2 failed), last accepted step at t = {t[-1]:.6f} s", file=log)
    for tk, vk, hk in zip(t[-8:], v[-8:], np.diff(t[-9:])):
        print(f"  t {tk:.9f} s, V {vk:.8e} m/s, h {hk:.2e} s", file=log)
    y = u[-1] * np.asarray(scale)
    edge = model.stick_velocity * np.sign(y[1])
    rates = {}
    for side, dv in (("outside", 1e-9), ("inside", -1e-9)):
        yy = y.copy()
        yy[1] = edge + np.sign(edge) * dv
        rates[side] = float(model.rhs(t[-1], jnp.asarray(yy), (params, exc))[1])
    probe["dVdt_at_edge"] = rates
    print(f"  dV/dt at the band edge V = {edge:g} m/s: {rates['outside']:.4g} m/s^2 outside, {rates['inside']:.4g} inside", file=log)
    out["probe"] = probe
    if args.json:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
