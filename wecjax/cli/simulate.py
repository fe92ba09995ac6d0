"""``wecjax simulate``: one sea state's realizations, their summary, and optionally the
trajectories (netCDF) and a plot of the motion."""

from __future__ import annotations

import json
import time
from pathlib import Path

from .. import defaults
from ._inputs import UsageError, add_machine_options, add_spectrum_options, finite, machine


def cmd_simulate(args) -> int:
    """``wecjax simulate``; exit status 1 if a realization's solve failed."""
    import jax
    import numpy as np

    from .. import observables
    from ..model import Compressible, Incompressible
    from ..simulate import SimulationResult, sea_excitation, simulate
    from ..waves import SeaState

    if args.duration <= 0:
        raise UsageError(f"--duration must be positive, got {args.duration}")
    if args.realizations < 1:
        raise UsageError(f"--realizations must be >= 1, got {args.realizations}")
    params = machine(args)
    sea = SeaState(hs=args.hs, tp=args.tp, spectrum=args.spectrum, gamma=args.gamma)
    model = Incompressible() if args.incompressible else Compressible()
    t1 = args.duration
    skip = t1 / 3 if args.skip is None else args.skip
    if not 0 <= skip < t1:
        raise UsageError(f"--skip must be in [0, duration), got {skip}")
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.realizations)

    @jax.jit
    def run(keys):
        excs = jax.vmap(lambda k: sea_excitation(k, sea, params.body, t1, scheme=args.scheme))(keys)
        sols = jax.vmap(lambda e: simulate(params, e, t1=t1, model=model, save_dt=args.save_dt, rtol=args.rtol, atol=args.rtol))(excs)
        stats = jax.vmap(lambda s, e: observables.summary(model, s, params, e, t_start=skip))(sols, excs)
        obs = jax.vmap(lambda s, e: observables.along(model, s, params, e))(sols, excs)
        return sols, stats, obs

    start = time.perf_counter()
    sols, stats, obs = jax.block_until_ready(run(keys))
    wall = time.perf_counter() - start
    codes = np.asarray(sols.result)
    summary = {
        "model": model.name,
        "hs": args.hs,
        "tp": args.tp,
        "cylinder.half_length": float(params.cylinder.half_length),  # parameters by their dotted path, as --set names them
        "cylinder.volume": float(params.cylinder.volume),
        "duration": t1,
        "statistics_from": skip,
        "n_realizations": args.realizations,
        "seed": args.seed,
        "max_abs_X": float(np.max(np.asarray(stats["max_abs_X"]))),
        "mean_cylinder_pressure": float(np.mean(np.asarray(stats["mean_cylinder_pressure"]))),
        "mean_hp_pressure": float(np.mean(np.asarray(stats["mean_hp_pressure"]))),
        "mean_power": float(np.mean(np.asarray(stats["mean_power"]))),
        "num_steps": int(np.sum(np.asarray(sols.num_steps))),
        "num_rejected_steps": int(np.sum(np.asarray(sols.num_rejected_steps))),
        "wall_seconds": wall,
        "solver_result": SimulationResult(int(codes.max())).name.lower() if codes.max() else "successful",
        "per_realization": {
            "solver_result": [SimulationResult(int(c)).name.lower() for c in codes],
            "max_abs_X": np.asarray(stats["max_abs_X"]).tolist(),
            "mean_cylinder_pressure": np.asarray(stats["mean_cylinder_pressure"]).tolist(),
            "num_steps": np.asarray(sols.num_steps).tolist(),
        },
        "units": {"max_abs_X": "m", "mean_cylinder_pressure": "Pa", "mean_hp_pressure": "Pa", "mean_power": "W", "wall_seconds": "s"},
    }
    if "blocked_fraction" in stats:
        summary["blocked_fraction"] = float(np.mean(np.asarray(stats["blocked_fraction"])))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _write_trajectories(out / "trajectories.nc", sols, obs, summary)
        _plot(out / "motion.png", sols, summary)
        (out / "summary.json").write_text(json.dumps(summary, indent=1))
        summary["files"] = [str(out / n) for n in ("trajectories.nc", "motion.png", "summary.json")]
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(
            f"{model.name} model, Hs = {args.hs} m, Tp = {args.tp} s, L = {summary['cylinder.half_length']} m, "
            f"{args.realizations} realization(s) x {t1} s in {wall:.1f} s wall"
        )
        print(f"  result: {summary['solver_result']}; {summary['num_steps']} steps ({summary['num_rejected_steps']} rejected)")
        print(
            f"  max |X| = {summary['max_abs_X']:.3f} m, mean cylinder pressure = {summary['mean_cylinder_pressure'] / 1e6:.2f} MPa, "
            f"mean power = {summary['mean_power'] / 1e3:.1f} kW (t >= {skip:g} s)"
        )
        if args.out:
            print(f"  wrote {', '.join(summary['files'])}")
    return 0 if codes.max() == 0 else 1


def _write_trajectories(path, sols, obs, summary):
    """The states and observables along each realization, with units, as netCDF."""
    import numpy as np
    import xarray as xr

    ts = np.asarray(sols.ts)[0]
    data = {name: (("realization", "time"), np.asarray(sols.ys[..., i])) for i, name in enumerate(sols.state_names)}
    for name in ("P_A", "P_B", "P_HP", "P_LP", "F_exc", "F_m", "generator_power"):
        data[name] = (("realization", "time"), np.asarray(obs[name]))
    ds = xr.Dataset(data, coords={"time": ts, "realization": np.arange(sols.ys.shape[0])})
    ds["solver_result"] = ("realization", np.asarray(sols.result))
    units = {
        "X": "m",
        "V": "m/s",
        "P_A": "Pa",
        "P_B": "Pa",
        "P_HP": "Pa",
        "P_LP": "Pa",
        "omega_m": "rad/s",
        "Q_HP": "m^3",
        "Q_LP": "m^3",
        "F_exc": "N",
        "F_m": "N",
        "generator_power": "W",
        "time": "s",
    }
    for name, unit in units.items():
        if name in ds.variables:
            ds[name].attrs["units"] = unit
    ds.attrs.update({k: v for k, v in summary.items() if isinstance(v, (int, float, str))})
    ds.to_netcdf(path, engine="h5netcdf")


def _plot(path, sols, summary):
    """X and V of the first three realizations, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ts = np.asarray(sols.ts)[0]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for i in range(min(3, sols.ys.shape[0])):
        axes[0].plot(ts, np.asarray(sols.ys[i, :, 0]), lw=0.7)
        axes[1].plot(ts, np.asarray(sols.ys[i, :, 1]), lw=0.7)
    axes[0].set_ylabel("X [m]")
    axes[1].set_ylabel("V [m/s]")
    axes[1].set_xlabel("t [s]")
    axes[0].set_title(f"{summary['model']}: Hs = {summary['hs']} m, Tp = {summary['tp']} s, L = {summary['cylinder.half_length']} m")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_parser(sub) -> None:
    d = defaults.SIMULATE
    s = sub.add_parser("simulate", help="simulate one sea state (an ensemble of realizations)")
    add_spectrum_options(s)
    s.add_argument("--hs", type=finite("--hs"), default=d["hs"], help=f"significant wave height [m] (default {d['hs']:g})")
    s.add_argument("--tp", type=finite("--tp"), default=d["tp"], help=f"peak period [s] (default {d['tp']:g})")
    s.add_argument("--duration", type=finite("--duration"), default=d["duration"], help=f"simulated time [s] (default {d['duration']:g})")
    s.add_argument("--realizations", type=int, default=d["realizations"], help=f"number of sea realizations (vmapped; default {d['realizations']})")
    s.add_argument("--seed", type=int, default=d["seed"], help=f"PRNG seed (default {d['seed']})")
    s.add_argument("--incompressible", action="store_true", help="the incompressible (Falcao 2007) model")
    s.add_argument("--scheme", choices=("paper", "stratified"), default=d["scheme"], help=f"wave frequency scheme (default {d['scheme']})")
    s.add_argument("--skip", type=finite("--skip"), help="start of the statistics window [s] (default duration/3)")
    s.add_argument("--save-dt", type=finite("--save-dt"), default=d["save_dt"], help=f"save interval [s] (default {d['save_dt']:g})")
    s.add_argument("--rtol", type=finite("--rtol"), default=d["rtol"], help=f"solver tolerance on scaled states (default {d['rtol']:g})")
    s.add_argument("--out", help="folder for trajectories.nc, motion.png and summary.json")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_machine_options(s)
    s.set_defaults(func=cmd_simulate)
