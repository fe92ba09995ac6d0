"""Calibration of the parameters the paper leaves out (wecjax/config.py, "calibrated" entries).

Targets (SPEC section 6):
* Hs = 4.25 m, Tp = 9.5 s, L = 2.5 m (Fig. 7): the motion stays inside the stroke (|X| < L,
  paper: within about +-2.5 m), there are blocked periods (incompressible model stuck), and
  the compressible model shows HFO in them (many more velocity reversals).
* Hs = 1.5 m (Fig. 17): mean cylinder pressure of the order of 5-10 MPa.
* The start: HP pressure near its operating point, so the 500 s the paper discards are enough.

Runs a small ensemble of each case for the paper's 1500 s and prints the figures.
"""

from _common import outdir, parser

import time

import jax
import jax.numpy as jnp
import numpy as np

import wecjax
from wecjax import observables


def velocity_reversal_rate(v, ts, t_start, threshold=1e-4):
    """Reversals of V per second, with hysteresis: a reversal needs |V| > ``threshold`` [m/s]
    on both sides, so the incompressible model's V ~ 1e-9 jitter while stuck is not counted."""
    w = ts >= t_start
    rates = []
    for row in v[:, w]:
        s = np.sign(row[np.abs(row) > threshold])
        rates.append(np.sum(s[1:] != s[:-1]))
    return np.mean(rates) / (ts[-1] - t_start)


def run_case(params, hs, n, t1, seed):
    sea = wecjax.SeaState(hs=hs, tp=9.5)
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    excs = jax.vmap(lambda k: wecjax.sea_excitation(k, sea, params.body, t1))(keys)
    out = {}
    for model in (wecjax.Compressible(), wecjax.Incompressible()):
        start = time.perf_counter()
        sols = jax.vmap(lambda e: wecjax.simulate(params, e, t1=t1, model=model, save_dt=0.02))(excs)
        print(f"  {model.name}: steps per realization {np.asarray(sols.num_steps).tolist()}, results {np.asarray(sols.result).tolist()}")
        sols.raise_for_status()
        stats = jax.vmap(lambda s, e: observables.summary(model, s, params, e, t_start=500.0))(sols, excs)
        obs = jax.vmap(lambda s, e: observables.along(model, s, params, e))(sols, excs)
        out[model.name] = (sols, stats, obs, time.perf_counter() - start)
    return out


def main():
    p = parser(__doc__)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--t1", type=float, default=1500.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    outdir(args.out)
    cases = {
        "Hs = 4.25 m (Fig. 7)": (wecjax.reference_config(), 4.25),
        "Hs = 1.5 m (Fig. 17)": (wecjax.reference_config(overrides={"hp.initial_pressure": 7.5e6}), 1.5),
    }
    for label, (params, hs) in cases.items():
        res = run_case(params, hs, args.realizations, args.t1, args.seed)
        print(f"== {label}, L = {float(params.cylinder.half_length)} m, {args.realizations} realizations x {args.t1:g} s")
        for name, (sols, stats, obs, wall) in res.items():
            ts = np.asarray(sols.ts[0])
            v = np.asarray(sols.state("V"))
            php = np.asarray(obs["P_HP"])
            drift = [float(php[:, (ts >= a) & (ts < a + 100)].mean()) / 1e6 for a in (0, 400, 900, 1400) if a < ts[-1]]
            line = (
                f"  {name:>14s}: max|X| {float(jnp.max(stats['max_abs_X'])):.2f} m (L = {float(params.cylinder.half_length)}), "
                f"mean sealed pressure {float(jnp.mean(stats['mean_cylinder_pressure'])) / 1e6:.2f} MPa, "
                f"power {float(jnp.mean(stats['mean_power'])) / 1e3:.0f} kW, "
                f"velocity reversals {velocity_reversal_rate(v, ts, 500.0):.2f} 1/s"
            )
            if "blocked_fraction" in stats:
                line += f", blocked {float(jnp.mean(stats['blocked_fraction'])):.0%} of the time"
            print(line)
            print(
                f"  {'':>14s}  HP pressure by 100 s window starting at 0/400/900/1400 s: {', '.join(f'{d:.2f}' for d in drift)} MPa; "
                f"{int(np.mean(np.asarray(sols.num_steps)))} steps per realization, {wall:.0f} s wall"
            )


if __name__ == "__main__":
    main()
