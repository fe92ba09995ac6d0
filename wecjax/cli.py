"""The ``wecjax`` command: parses, reports, never computes physics itself.

Subcommands: ``run``, ``site``, ``simulate``, ``optimise``, ``config``, ``table1``. Bad input ends with a one-line
``wecjax: error: ...`` naming the parameter and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path


import numpy as np

from . import defaults
from .presets import PRESETS

TABLE1_LENGTHS = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)


class UsageError(Exception):
    pass


def compilation_cache_dir(environ=os.environ) -> str | None:
    """Where the ``wecjax`` command keeps JAX's persistent compilation cache, or None for none.

    ``WECJAX_COMPILE_CACHE`` names the folder; "off" (or "0", or empty) turns the cache off.
    Unset, it is ``$XDG_CACHE_HOME/wecjax/xla`` (``~/.cache/wecjax/xla``), unless JAX's own
    ``JAX_COMPILATION_CACHE_DIR`` is set, which is then left to JAX. The cache holds at most
    1 GiB (about 2000 programs; the least recently used go first). A compiled program is
    reused whenever the same function, shapes, settings, JAX version and machine come again
    (the machine's and the sea's values are traced, so another sea state or cylinder volume
    reuses it; another cylinder length changes the number of bore levels ``wecjax run`` uses),
    so a second ``wecjax run`` skips most of its compile time.
    """
    value = environ.get("WECJAX_COMPILE_CACHE")
    if value is not None:
        return None if value.strip().lower() in ("", "0", "off", "false", "no") else value
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "wecjax", "xla")


def loop_kernels_wanted(environ=os.environ) -> bool:
    """Whether ``wecjax run`` asks XLA to compile the fused solver's inner loops as one
    kernel each (:func:`wecjax.fused.request_loop_kernels`): yes, unless
    ``WECJAX_LOOP_KERNELS`` is "off" (or "0", or empty)."""
    return environ.get("WECJAX_LOOP_KERNELS", "on").strip().lower() not in ("", "0", "off", "false", "no")


def _setup_jax(args=None):
    import jax
    from jax._src import xla_bridge

    from .fused import request_loop_kernels

    # For `run`, `optimise` and `site`, whose fused solves use the inner loops (Batching.steps_per_write).
    if getattr(args, "func", None) in (cmd_run, cmd_optimise, cmd_site) and loop_kernels_wanted():
        request_loop_kernels()  # read when the backend starts (none if it has); LocalCluster workers inherit it
    jax.config.update("jax_enable_x64", True)
    cache = compilation_cache_dir()
    if cache is not None:
        try:
            os.makedirs(cache, exist_ok=True)
        except OSError as err:
            print(f"wecjax: no compilation cache ({err}); set WECJAX_COMPILE_CACHE to a writable folder or to off", file=sys.stderr)
        else:
            jax.config.update("jax_compilation_cache_dir", cache)
            if jax.config.jax_compilation_cache_max_size < 0:  # JAX's default: unbounded
                jax.config.update("jax_compilation_cache_max_size", 1 << 30)  # 1 GiB, least recently used evicted
            os.environ["JAX_COMPILATION_CACHE_DIR"] = cache  # Dask LocalCluster workers inherit it
    devices = getattr(args, "devices", None)
    if devices is None or getattr(args, "workers", None) is not None or getattr(args, "scheduler", None) is not None:
        return
    if devices < 0:
        raise UsageError("--devices must be >= 0 (0: one per core)")
    n = (os.cpu_count() or 1) if devices == 0 else devices
    if xla_bridge.backends_are_initialized():  # e.g. main() called from a process that already used JAX
        if devices != 0 and jax.local_device_count() != n:  # said only when asked for explicitly
            print(
                f"wecjax: JAX is already initialised with {jax.local_device_count()} device(s); --devices {devices} cannot change that in this process",
                file=sys.stderr,
            )
        return
    jax.config.update("jax_num_cpu_devices", n)  # no computation has run yet, so this still takes effect


def _finite(name):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        return value

    return parse


def _preset(args) -> dict:
    """The --preset machine's overrides {dotted path: value} (empty without --preset)."""
    from .config import preset

    name = getattr(args, "preset", None)
    return {} if name is None else dict(preset(name))


def _overrides(args, *, with_preset: bool = True) -> dict:
    """--preset's overrides, then the --set PATH=VALUE pairs (which win), {dotted path: value}."""
    out = _preset(args) if with_preset else {}
    for item in getattr(args, "set", None) or []:
        if "=" not in item:
            raise UsageError(f"--set expects PATH=VALUE (e.g. motor.generator_damping=15), got {item!r}")
        path, value = item.split("=", 1)
        try:
            out[path.strip()] = _finite(path.strip())(value)
        except argparse.ArgumentTypeError as err:
            raise UsageError(f"--set {err}") from None
    return out


def _body(args):
    """--body FILE.nc (with --drop-frequencies, --max-frequency) as a BodyFile, or None."""
    from .config import BodyFile

    path = getattr(args, "body", None)
    if path is None:
        if getattr(args, "drop_frequencies", None) is not None or getattr(args, "max_frequency", None) is not None:
            raise UsageError("--drop-frequencies and --max-frequency apply to --body FILE.nc")
        return None
    if not Path(path).is_file():
        raise UsageError(f"--body {path}: no such file")
    drop = args.drop_frequencies
    if drop is not None and drop != "irregular":
        try:
            drop = tuple(float(w) for w in drop.split(","))
        except ValueError:
            raise UsageError(f"--drop-frequencies expects 'irregular' or frequencies in rad/s separated by commas, got {drop!r}") from None
    body = BodyFile(str(path), drop, args.max_frequency)
    import warnings

    with warnings.catch_warnings(record=True) as caught:  # read it now: its problems before any long work, as one line each
        warnings.simplefilter("always")
        body.hydro()
    for w in caught:
        print(f"wecjax: warning: {body.path}: {w.message}", file=sys.stderr)
    return body


def _params(args):
    from .config import reference_config

    kwargs = {"overrides": _overrides(args), "body": _body(args)}
    if getattr(args, "length", None) is not None:
        kwargs["half_length"] = args.length
    if getattr(args, "volume", None) is not None:
        kwargs["volume"] = args.volume
    try:
        return reference_config(**kwargs)
    except KeyError as err:
        raise UsageError(str(err.args[0])) from None


def cmd_table1(args) -> int:
    from .config import reference_config
    from .pto import stiffness_table

    from .config import PAPER

    overrides = _overrides(args)
    beta = overrides.pop("oil.bulk_modulus", PAPER["table1_bulk_modulus"])
    if beta <= 0:
        raise UsageError(f"oil.bulk_modulus must be positive, got {beta}")
    try:
        p = reference_config(overrides=overrides)
    except KeyError as err:
        raise UsageError(str(err.args[0])) from None
    rows = stiffness_table(
        TABLE1_LENGTHS,
        float(p.cylinder.volume),
        float(p.cylinder.area_ratio),
        beta,
        float(p.body.mass + p.body.added_mass_inf),
        float(p.body.hydrostatic_stiffness),
    )
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"Table 1 (V = {float(p.cylinder.volume):.6g} m^3, alpha = {float(p.cylinder.area_ratio)}, beta = {beta:.3g} Pa)")
        print(f"{'L [m]':>6s} {'D [m]':>7s} {'X_min [m]':>10s} {'K_min [1e7 N/m]':>16s} {'omega_min [rad/s]':>18s}")
        for r in rows:
            print(f"{r['L']:6.1f} {r['D']:7.4f} {r['X_min']:10.4f} {r['K_min'] / 1e7:16.4f} {r['omega_min']:18.2f}")
    return 0


def cmd_config(args) -> int:
    from .config import to_dict

    params = _params(args)
    table = to_dict(params)
    body = _body(args)
    if body is not None:
        from .radiation import fit_state_space

        for path in ("body.mass", "body.added_mass_inf", "body.hydrostatic_stiffness"):
            table[path]["source"] = f"from {body.path}"
        fit = fit_state_space(body.hydro(), int(params.body.radiation.order)).summary()
        for key, value in fit.items():
            if key != "order":
                table[f"body.radiation.{key}"] = {"value": float(value), "unit": "-", "source": f"the radiation fit to {body.path}"}
    preset, given = _preset(args), _overrides(args, with_preset=False)
    for path in preset.keys() | given.keys():
        if path in table:  # the reference's source no longer describes the value
            table[path]["source"] = "set on the command line" if path in given else f"preset {args.preset!r} (wecjax.presets)"
    if args.json:
        print(json.dumps(table, indent=1))
    else:
        for path, entry in table.items():
            print(f"{path:<32s} {entry['value']:>12.6g} {entry['unit']:<10s} {entry['source']}")
    return 0


def cmd_simulate(args) -> int:
    import jax
    import numpy as np

    from . import observables
    from .model import Compressible, Incompressible
    from .simulate import SimulationResult, sea_excitation, simulate
    from .waves import SeaState

    if args.duration <= 0:
        raise UsageError(f"--duration must be positive, got {args.duration}")
    if args.realizations < 1:
        raise UsageError(f"--realizations must be >= 1, got {args.realizations}")
    params = _params(args)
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


TEXT_OPTIONS = {"solver": ("fused", "diffrax"), "spectrum": ("bretschneider", "jonswap"), "model": ("compressible", "incompressible")}


def _dask_client(args):
    """A dask.distributed Client for --workers (a LocalCluster) or --scheduler, else None."""
    if args.workers is None and args.scheduler is None:
        return None
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    try:
        from dask.distributed import Client

        from wecjax.cluster import local_client
    except ImportError:
        raise UsageError("--workers and --scheduler need Dask: pip install 'wecjax[distributed]'") from None
    if args.scheduler is not None:
        return Client(args.scheduler)
    if args.workers < 0:
        raise UsageError("--workers must be >= 0 (0: one per core)")
    # One single-threaded worker process per core, each pinned to its own CPU (wecjax.cluster).
    return local_client(args.workers, pin=args.pin)


def _toml_number(key: str, value, path) -> float:
    """A TOML value that must be a finite number, or a UsageError naming the key and the file."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise UsageError(f"{key} in {path} must be a finite number, got {value!r}")
    return value


def _options(args, defaults: dict) -> tuple[dict, dict]:
    """A command's options and parameter overrides {dotted path: value}: ``defaults``, then the
    --config TOML file's keys and [parameters] table, then the command line (--preset's
    overrides first, then the file's, then --set's and the named options')."""
    import tomllib

    opts = dict(defaults)
    overrides = _preset(args)
    if getattr(args, "config", None):
        try:
            table = tomllib.loads(Path(args.config).read_text())
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise UsageError(f"cannot read --config {args.config}: {err}") from None
        for key, value in table.items():
            name = key.replace("-", "_")
            if key == "parameters":
                if not isinstance(value, dict):
                    raise UsageError(f"[parameters] in {args.config} must be a table of dotted paths and numbers")
                for k, v in value.items():
                    overrides[k] = _toml_number(f"parameters.{k}", v, args.config)
            elif name in opts:
                if name in TEXT_OPTIONS:
                    if value not in TEXT_OPTIONS[name]:
                        raise UsageError(f"{key} in {args.config} must be one of {list(TEXT_OPTIONS[name])}, got {value!r}")
                    opts[name] = value
                else:
                    opts[name] = _toml_number(key, value, args.config)
            else:
                raise UsageError(f"unknown key {key!r} in {args.config}; known: {sorted(opts)} and a [parameters] table")
    for key in opts:
        if getattr(args, key, None) is not None:
            opts[key] = getattr(args, key)
    overrides.update(_overrides(args, with_preset=False))
    return opts, overrides


def cmd_run(args) -> int:
    from .study import StudySettings, run_study

    opts, overrides = _options(args, defaults.RUN)
    settings = StudySettings(
        hs=float(opts["hs"]),
        tp=float(opts["tp"]),
        half_length=float(opts["length"]),
        volume=None if opts["volume"] is None else float(opts["volume"]),
        realizations=int(opts["realizations"]),
        batch=int(opts["batch"]),
        seed=int(opts["seed"]),
        duration=float(opts["duration"]),
        t_start=float(opts["t_start"]),
        chunk=float(opts["chunk"]),
        solver=str(opts["solver"]),
        spectrum=str(opts["spectrum"]),
        gamma=float(opts["gamma"]),
        body=_body(args),
        incompressible=not args.no_incompressible,
        overrides=tuple(sorted(overrides.items())),
    )
    try:
        settings.params()  # validate before any long work
        settings.sea()
    except KeyError as err:
        raise UsageError(str(err.args[0])) from None
    from .study import StudyError

    client = _dask_client(args)
    try:
        summary = run_study(settings, args.out, progress=lambda msg: print(msg, file=sys.stderr, flush=True), client=client)
    except StudyError as err:
        raise UsageError(str(err)) from None
    except KeyboardInterrupt:
        print(
            f"wecjax: interrupted; the finished batches are kept in {Path(args.out) / 'batches'}: rerun the same command to resume from them", file=sys.stderr
        )
        return 130
    finally:
        if client is not None:
            client.close()  # and the LocalCluster of --workers, which the client owns
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        pc = summary.get("paper_comparison")
        print(
            f"{summary['n_realizations']} realizations, Hs = {settings.hs} m, Tp = {settings.tp} s, L = {settings.half_length} m; "
            f"{summary['wall_seconds']:.0f} s wall; results in {args.out}"
        )
        k = int(np.argmax(summary["bore_wear_rate"]))
        print(f"  peak bore wear rate {summary['bore_wear_rate'][k]:.3g} +- {summary['bore_wear_rate_ci'][k]:.2g} m/s at X = {summary['levels'][k]:.2f} m")
        print(
            f"  ring wear rate {summary['ring_wear_rate']:.3g} m/s, velocity zero crossings {summary['velocity_zero_crossing_rate']:.3f} 1/s, "
            f"mean power {summary['mean_power'] / 1e3:.1f} kW"
        )
        if pc:
            print(
                f"  at X = {pc['level']:.2f} m: bore wear {pc['bore_wear_rate'][0]:.3g} m/s (paper {pc['bore_wear_rate'][1]:.3g}), "
                f"incompressible {pc['bore_wear_rate_incompressible'][0]:.3g} m/s (paper {pc['bore_wear_rate_incompressible'][1]:.3g})"
            )
    return 0


def _site_sea_states(args):
    """The --sea-states, --scatter or --ndbc input as SeaStates (warnings, e.g. weights normalised, on stderr)."""
    import warnings

    from . import ndbc, seastates

    shape = dict(spectrum=args.spectrum, gamma=args.gamma)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if args.sea_states:
                states = seastates.read_sea_states(args.sea_states, **shape)
            elif args.scatter:
                states = seastates.read_scatter(args.scatter, units=args.scatter_units, **shape)
            else:
                record = ndbc.read_swden_files(args.ndbc)
                if record.skipped:
                    print(f"wecjax: {record.skipped} hourly spectra with missing values (999) skipped", file=sys.stderr)
                states = ndbc.bin_spectra(record, **shape)
        except seastates.SiteDataError as err:
            raise UsageError(str(err)) from None
    for w in caught:
        print(f"wecjax: warning: {w.message}", file=sys.stderr)
    return states


def cmd_site(args) -> int:
    from .site import SiteError, SiteSettings, run_site

    opts, overrides = _options(args, defaults.SITE)
    args.spectrum, args.gamma = opts["spectrum"], opts["gamma"]  # the sea states' shape, for _site_sea_states
    if args.gamma < 1:
        raise UsageError(f"--gamma must be >= 1, got {args.gamma}")
    states = _site_sea_states(args)
    try:
        settings = SiteSettings(
            realizations=int(opts["realizations"]),
            duration=float(opts["duration"]),
            t_start=float(opts["t_start"]),
            chunk=float(opts["chunk"]),
            seed=int(opts["seed"]),
            cut_out_hs=opts["cut_out_hs"],
            wear_limit=float(opts["wear_limit"]),
            model=str(opts["model"]),
            overrides=tuple(sorted(overrides.items())),
            body=_body(args),
        )
        settings.params()  # validate before any long work
    except SiteError as err:
        raise UsageError(str(err)) from None
    except KeyError as err:
        raise UsageError(str(err.args[0])) from None
    client = _dask_client(args)
    try:
        summary = run_site(states, settings, args.out, progress=lambda msg: print(msg, file=sys.stderr, flush=True), client=client)
    except SiteError as err:
        raise UsageError(str(err)) from None
    except KeyboardInterrupt:
        print(
            f"wecjax: interrupted; the finished sea states are kept in {Path(args.out) / 'sea_states'}: rerun the same command to resume from them",
            file=sys.stderr,
        )
        return 130
    finally:
        if client is not None:
            client.close()
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(
            f"{summary['n_sea_states']} sea states ({summary['n_simulated']} simulated, {summary['cut_out_hours']:.0f} h/yr above the cut-out); "
            f"results in {args.out}"
        )
        print(
            f"  peak annual bore wear {1e6 * summary['peak_annual_bore_wear']:.3g} +- {1e6 * summary['peak_annual_bore_wear_ci']:.2g} um/yr "
            f"at X = {summary['peak_position']:.2f} m; {summary['years_to_wear_limit']:.3g} years to {1e3 * summary['wear_limit']:.3g} mm"
        )
        print(
            f"  annual ring wear {1e6 * summary['annual_ring_wear']:.3g} um/yr; annual energy {summary['annual_energy_mwh']:.4g} "
            f"+- {summary['annual_energy_mwh_ci']:.2g} MWh/yr"
        )
    return 0


def _optimise_solver(differentiation: str = "forward"):
    from .fused import presets

    return presets.OPTIMISE_REVERSE if differentiation == "reverse" else presets.OPTIMISE


def cmd_optimise(args) -> int:
    from .design import DESIGN_BOUNDS, design_study
    from .montecarlo import StreamSettings
    from .site_design import REVERSE_FROM
    from .waves import SeaState

    if args.iterations < 0 or args.realizations < 1:
        raise UsageError("--iterations must be >= 0 and --realizations >= 1")
    site = args.sea_states or args.scatter or args.ndbc
    if not site and (args.elasticities or args.cut_out_hs is not None):
        raise UsageError("--elasticities and --cut-out-hs need a site (--sea-states, --scatter or --ndbc)")
    if args.elasticities and args.realizations % 4:
        raise UsageError(f"--elasticities splits the realizations into 4 groups: --realizations must be a multiple of 4, got {args.realizations}")
    params = _params(args)
    settings = StreamSettings(duration=args.duration, t_start=args.t_start, chunk=args.chunk, soft_width=args.soft_width)
    n_free = len(args.params or DESIGN_BOUNDS)
    mode = args.gradient if args.gradient != "auto" else ("reverse" if n_free >= REVERSE_FROM else "forward")
    solver = _optimise_solver(mode) if args.solver == "fused" else None

    def progress(rec):
        print(
            f"iteration {rec['iteration']:3d}: objective {rec['objective']:.5f}, bore wear peak {rec['bore_wear_peak']:.4g} m/s, "
            f"ring {rec['ring_wear_rate']:.4g} m/s, power {rec['mean_power'] / 1e3:.1f} kW" + (f", {rec['failed']} failed" if rec["failed"] else ""),
            file=sys.stderr,
            flush=True,
        )

    common = dict(
        realizations=args.realizations,
        seed=args.seed,
        settings=settings,
        iterations=args.iterations,
        learning_rate=args.lr,
        power_fraction=args.power_fraction,
        names=args.params,
        keep=args.keep,
        ring_weight=args.ring_weight,
        progress=progress,
        solver=solver,
    )
    if site:
        from .site_design import site_design_study

        result = site_design_study(params, _site_sea_states(args), cut_out_hs=args.cut_out_hs, elasticities=args.elasticities, **common)
    else:
        result = design_study(params, sea=SeaState(hs=args.hs, tp=args.tp, spectrum=args.spectrum, gamma=args.gamma), **common)
    result["gradient"] = mode
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "optimise.json").write_text(json.dumps(result, indent=1))
    if args.json:
        print(json.dumps(result, indent=1))
    elif site:
        for name, r in (("reference", result["out_of_sample"]["reference"]), ("best", result["out_of_sample"]["best"])):
            print(
                f"{name + ':':<10s} peak annual bore wear {1e6 * r['peak_annual_bore_wear']:.4g} +- {1e6 * r['peak_annual_bore_wear_ci']:.2g} "
                f"um/yr, ring {1e6 * r['annual_ring_wear']:.4g} um/yr, energy {r['annual_energy_mwh']:.4g} MWh/yr (fresh realizations)"
            )
        print("design: " + ", ".join(f"{k} {v:.4g}" for k, v in result["design"].items()))
        for k, e in result.get("elasticities", {}).items():
            print(f"  d log J / d log {k}: {e['elasticity']:+.3f} +- {e['ci']:.3f}")
    else:
        ref = result["reference"]
        print(f"reference: bore wear peak {ref['bore_wear_peak']:.4g} m/s, ring {ref['ring_wear_rate']:.4g} m/s, power {ref['mean_power'] / 1e3:.1f} kW")
        print(
            f"best:      bore wear peak {result['bore_wear_peak']:.4g} m/s, ring {result['ring_wear_rate']:.4g} m/s, power {result['mean_power'] / 1e3:.1f} kW"
        )
        print("design: " + ", ".join(f"{k} {v:.4g}" for k, v in result["design"].items()))
    return 0


def _design_names() -> list[str]:
    from .design import DESIGN_BOUNDS

    return list(DESIGN_BOUNDS)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wecjax", description="Heaving-buoy WEC with a compressible hydraulic PTO: simulation and wear.")
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("table1", help="the paper's Table 1: minimum fluid stiffness and natural frequency per cylinder length")
    t.add_argument("--json", action="store_true", help="print a JSON list of {L, D, X_min, K_min, omega_min} (SI)")
    t.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="a parameter by dotted path (repeatable); oil.bulk_modulus defaults here to 1.0e9 [Pa], "
        "the value that reproduces the paper's Table 1 (the dynamic reference uses 1.4e9)",
    )
    t.set_defaults(func=cmd_table1)

    def spectrum_options(q, default=True):
        q.add_argument(
            "--spectrum", choices=("bretschneider", "jonswap"), default="bretschneider" if default else None, help="wave spectrum (default bretschneider)"
        )
        q.add_argument("--gamma", type=_finite("--gamma"), default=3.3 if default else None, help="JONSWAP peak enhancement factor (default 3.3)")

    def site_inputs(q, required):
        source = q.add_mutually_exclusive_group(required=required)
        source.add_argument("--sea-states", metavar="CSV", help="CSV of Hm0 [m], Te and/or Tp [s], weights (e.g. MHKiT's PacWave clusters)")
        source.add_argument("--scatter", metavar="CSV", help="occurrence table: corner cell 'Hm0\\Te' (or Tp), Te bins across, Hm0 rows")
        source.add_argument(
            "--ndbc",
            metavar="FILE",
            nargs="+",
            help="NDBC spectral density files (swden; either layout, .gz or not), "
            "binned 0.5 m x 1 s in Hm0 x Te, each bin simulated from its mean measured spectrum",
        )
        q.add_argument(
            "--scatter-units",
            choices=("auto", "percent", "hours"),
            default="auto",
            help="of --scatter (default auto: percent if the table sums to 100, else hours)",
        )
        q.add_argument("--cut-out-hs", dest="cut_out_hs", type=_finite("--cut-out-hs"), help="Hm0 [m] above which the machine is locked (default: never)")

    def machine_options(q):
        q.add_argument("--length", type=_finite("--length"), help=f"cylinder half length L [m] (default {defaults.RUN['length']:g})")
        q.add_argument(
            "--volume", type=_finite("--volume"), help="cylinder volume V = 2 A_p L [m^3] (default 0.100531, the reference's at any L: the bore follows)"
        )
        q.add_argument(
            "--set",
            action="append",
            metavar="PATH=VALUE",
            help="any parameter by its dotted path, as `wecjax config` lists them, e.g. motor.generator_damping=15 or hp.precharge_pressure=5e6 (repeatable)",
        )
        q.add_argument(
            "--body",
            metavar="FILE.nc",
            help="your own buoy: a Capytaine dataset (added mass, damping, excitation; mass and "
            "hydrostatic stiffness from its inertia_matrix and hydrostatic_stiffness, else --set body.mass=... "
            "body.hydrostatic_stiffness=...)",
        )
        q.add_argument(
            "--drop-frequencies",
            metavar="irregular|W1,W2",
            help="with --body: drop BEM irregular frequencies ('irregular': negative damping and isolated spikes, found and named) or the listed ones [rad/s]",
        )
        q.add_argument("--max-frequency", type=_finite("--max-frequency"), help="with --body: drop the table above this [rad/s]")
        q.add_argument(
            "--preset",
            choices=sorted(PRESETS),
            help="start from a named machine instead of the reference: "
            + "; ".join(f"{k}: {v['description']}" for k, v in PRESETS.items())
            + " (the options above and --set override it)",
        )

    c = sub.add_parser("config", help="the full reference parameter set with units and sources")
    c.add_argument("--json", action="store_true")
    machine_options(c)
    c.set_defaults(func=cmd_config)

    s = sub.add_parser("simulate", help="simulate one sea state (an ensemble of realizations)")
    spectrum_options(s)
    s.add_argument("--hs", type=_finite("--hs"), default=4.25, help="significant wave height [m] (default 4.25)")
    s.add_argument("--tp", type=_finite("--tp"), default=9.5, help="peak period [s] (default 9.5)")
    s.add_argument("--duration", type=_finite("--duration"), default=200.0, help="simulated time [s] (default 200)")
    s.add_argument("--realizations", type=int, default=1, help="number of sea realizations (vmapped; default 1)")
    s.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    s.add_argument("--incompressible", action="store_true", help="the incompressible (Falcao 2007) model")
    s.add_argument("--scheme", choices=("paper", "stratified"), default="paper", help="wave frequency scheme")
    s.add_argument("--skip", type=_finite("--skip"), help="start of the statistics window [s] (default duration/3)")
    s.add_argument("--save-dt", type=_finite("--save-dt"), default=0.05, help="save interval [s] (default 0.05)")
    s.add_argument("--rtol", type=_finite("--rtol"), default=1e-6, help="solver tolerance on scaled states (default 1e-6)")
    s.add_argument("--out", help="folder for trajectories.nc, motion.png and summary.json")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    machine_options(s)
    s.set_defaults(func=cmd_simulate)

    r = sub.add_parser("run", help="the main job: Monte Carlo bore and ring wear study (resumable)")
    spectrum_options(r, default=False)
    r.add_argument("--hs", type=_finite("--hs"), help=f"significant wave height [m] (default {defaults.RUN['hs']:g})")
    r.add_argument("--tp", type=_finite("--tp"), help=f"peak period [s] (default {defaults.RUN['tp']:g})")
    r.add_argument("--realizations", type=int, help=f"number of sea realizations (default {defaults.RUN['realizations']})")
    r.add_argument("--batch", type=int, help=f"realizations per batch, each saved when done (default {defaults.RUN['batch']})")
    r.add_argument("--seed", type=int, help=f"PRNG seed (default {defaults.RUN['seed']})")
    r.add_argument("--duration", type=_finite("--duration"), help=f"simulated time [s] (default {defaults.RUN['duration']:g})")
    r.add_argument("--t-start", dest="t_start", type=_finite("--t-start"), help=f"statistics start [s] (default {defaults.RUN['t_start']:g})")
    r.add_argument("--chunk", type=_finite("--chunk"), help=f"streaming chunk [s] (default {defaults.RUN['chunk']:g})")
    r.add_argument(
        "--solver",
        choices=("fused", "diffrax"),
        help="fused (default): wecjax.fused.FusedSolver, each batch one fused solve, several times faster than diffrax: vmapped diffrax Kvaerno3 solves",
    )
    r.add_argument("--config", help="TOML file: any of the options above as keys, and a [parameters] table of dotted paths")
    r.add_argument("--no-incompressible", action="store_true", help="skip the incompressible comparison")
    r.add_argument("--workers", type=int, help="run the batches on a local Dask cluster of this many worker processes (0: one per core)")
    r.add_argument("--scheduler", help="run the batches on an existing Dask cluster, e.g. tcp://host:8786")
    r.add_argument(
        "--pin",
        dest="pin",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with --workers: pin each worker process to its own CPU (see wecjax.cluster); default: only when the workers take every CPU",
    )
    r.add_argument(
        "--devices",
        type=int,
        default=0,
        help="in-process: JAX CPU devices, one batch on each at once with the fused solver (default 0: one per core; 1: one batch at a time)",
    )
    r.add_argument("--out", default="results/run", help="output folder (default results/run); rerun to resume")
    r.add_argument("--json", action="store_true", help="print summary.json")
    machine_options(r)
    r.set_defaults(func=cmd_run)

    si = sub.add_parser("site", help="lifetime wear at a site: Monte Carlo wear in every sea state, weighted by occurrence (resumable)")
    site_inputs(si, required=True)
    spectrum_options(si, default=False)
    d = defaults.SITE
    si.add_argument("--realizations", type=int, help=f"realizations per sea state (default {d['realizations']})")
    si.add_argument("--duration", type=_finite("--duration"), help=f"simulated time per realization [s] (default {d['duration']:g})")
    si.add_argument("--t-start", dest="t_start", type=_finite("--t-start"), help=f"statistics start [s] (default {d['t_start']:g})")
    si.add_argument("--chunk", type=_finite("--chunk"), help=f"streaming chunk [s] (default {d['chunk']:g})")
    si.add_argument("--seed", type=int, help=f"master seed; sea state s uses fold_in(PRNGKey(seed), s) (default {d['seed']})")
    si.add_argument(
        "--wear-limit",
        type=_finite("--wear-limit"),
        help=f"bore wear depth [m] that ends the cylinder's life (default {d['wear_limit']:g}: the H9 tolerance of the 160 mm bore)",
    )
    si.add_argument("--model", choices=("compressible", "incompressible"), help=f"oil model (default {d['model']})")
    si.add_argument("--config", help="TOML file: any of these options as keys, and a [parameters] table of dotted paths")
    si.add_argument("--workers", type=int, help="run the sea states on a local Dask cluster of this many worker processes (0: one per core)")
    si.add_argument("--scheduler", help="run the sea states on an existing Dask cluster, e.g. tcp://host:8786")
    si.add_argument(
        "--pin",
        dest="pin",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with --workers: pin each worker process to its own CPU (default: only when the workers take every CPU)",
    )
    si.add_argument("--devices", type=int, default=0, help="JAX CPU devices sharing each sea state's realizations (default 0: one per core)")
    si.add_argument("--out", default="results/site", help="output folder (default results/site); rerun to resume")
    si.add_argument("--json", action="store_true", help="print summary.json")
    machine_options(si)
    si.set_defaults(func=cmd_site)

    o = sub.add_parser(
        "optimise",
        help="gradient-based design for lower bore wear at no less than a target power (one sea state, "
        "or a site's lifetime wear with --sea-states, --scatter or --ndbc)",
    )
    spectrum_options(o)
    site_inputs(o, required=False)
    o.add_argument(
        "--elasticities",
        action="store_true",
        help="with a site: d log J / d log p of the reference design for every free parameter, with 95 %% intervals "
        "(4 groups of realizations; --realizations a multiple of 4)",
    )
    o.add_argument("--hs", type=_finite("--hs"), default=4.25)
    o.add_argument("--tp", type=_finite("--tp"), default=9.5)
    o.add_argument("--realizations", type=int, default=4, help="sea realizations (common random numbers; default 4)")
    o.add_argument("--seed", type=int, default=0)
    o.add_argument("--iterations", type=int, default=15, help="Adam steps (default 15); 0 evaluates the starting design without a gradient")
    o.add_argument("--lr", type=_finite("--lr"), default=0.05, help="Adam learning rate in the design coordinates")
    o.add_argument("--duration", type=_finite("--duration"), default=300.0, help="simulated time per realization [s] (default 300)")
    o.add_argument("--t-start", dest="t_start", type=_finite("--t-start"), default=100.0)
    o.add_argument("--chunk", type=_finite("--chunk"), default=50.0)
    o.add_argument("--soft-width", type=_finite("--soft-width"), default=0.02, help="smoothing width of the soft counts [m]")
    o.add_argument("--power-fraction", type=_finite("--power-fraction"), default=0.95, help="target power as a fraction of the reference's")
    o.add_argument(
        "--params",
        nargs="+",
        metavar="NAME",
        help="free design parameters by dotted path (default: all of " + " ".join(_design_names()) + ")",
    )
    o.add_argument(
        "--keep", choices=("force", "pressure"), help="how the machine follows a new cylinder (see wecjax.config.resize_cylinder); default: nothing follows"
    )
    o.add_argument(
        "--ring-weight",
        dest="ring_weight",
        type=_finite("--ring-weight"),
        default=0.5,
        help="weight of the normalised ring wear in the objective (default 0.5)",
    )
    o.add_argument(
        "--solver",
        choices=("fused", "diffrax"),
        default="fused",
        help="fused (default): the fused ensemble solver, gradient as --gradient says; diffrax: vmapped "
        "diffrax Kvaerno3 solves, gradient by reverse mode (several times slower)",
    )
    o.add_argument(
        "--gradient",
        choices=("auto", "forward", "reverse"),
        default="auto",
        help="with the fused solver: forward mode (one tangent per design parameter), reverse mode (its discrete "
        "adjoint: one backward pass whatever the number of parameters, longer to compile) or auto (default: "
        "reverse from wecjax.site_design.REVERSE_FROM free parameters on, where it becomes the cheaper)",
    )
    o.add_argument(
        "--devices",
        type=int,
        default=0,
        help="JAX CPU devices, each taking an equal share of the realizations with the fused solver (default 0: one per core, when they divide --realizations)",
    )
    o.add_argument("--out", help="folder for optimise.json")
    o.add_argument("--json", action="store_true", help="print history, design, bore_wear_peak, ring_wear_rate, mean_power and the reference's")
    machine_options(o)
    o.set_defaults(func=cmd_optimise)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .params import ParameterError

    try:
        _setup_jax(args)
        return args.func(args)
    except (UsageError, ParameterError, ValueError) as err:
        print(f"wecjax: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. piped into head
        return 0


if __name__ == "__main__":
    sys.exit(main())
