"""``wecjax run``: the main job, a resumable Monte Carlo bore and ring wear study of one sea
state (:func:`wecjax.study.run_study`), with the incompressible comparison."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .. import defaults
from ._inputs import UsageError, add_cluster_options, add_machine_options, add_spectrum_options, body_file, dask_client, finite, options


def cmd_run(args) -> int:
    """``wecjax run``."""
    from ..study import StudySettings, run_study

    opts, overrides = options(args, defaults.RUN)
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
        body=body_file(args),
        incompressible=not args.no_incompressible,
        overrides=tuple(sorted(overrides.items())),
    )
    try:
        settings.params()  # validate before any long work
        settings.sea()
    except KeyError as err:
        raise UsageError(str(err.args[0])) from None
    from ..study import StudyError

    client = dask_client(args)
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


def add_parser(sub) -> None:
    r = sub.add_parser("run", help="the main job: Monte Carlo bore and ring wear study (resumable)")
    add_spectrum_options(r, default=False)
    r.add_argument("--hs", type=finite("--hs"), help=f"significant wave height [m] (default {defaults.RUN['hs']:g})")
    r.add_argument("--tp", type=finite("--tp"), help=f"peak period [s] (default {defaults.RUN['tp']:g})")
    r.add_argument("--realizations", type=int, help=f"number of sea realizations (default {defaults.RUN['realizations']})")
    r.add_argument("--batch", type=int, help=f"realizations per batch, each saved when done (default {defaults.RUN['batch']})")
    r.add_argument("--seed", type=int, help=f"PRNG seed (default {defaults.RUN['seed']})")
    r.add_argument("--duration", type=finite("--duration"), help=f"simulated time [s] (default {defaults.RUN['duration']:g})")
    r.add_argument("--t-start", dest="t_start", type=finite("--t-start"), help=f"statistics start [s] (default {defaults.RUN['t_start']:g})")
    r.add_argument("--chunk", type=finite("--chunk"), help=f"streaming chunk [s] (default {defaults.RUN['chunk']:g})")
    r.add_argument(
        "--solver",
        choices=("fused", "diffrax"),
        help="fused (default): wecjax.fused.FusedSolver, each batch one fused solve, several times faster than diffrax: vmapped diffrax Kvaerno3 solves",
    )
    r.add_argument("--config", help="TOML file: any of the options above as keys, and a [parameters] table of dotted paths")
    r.add_argument("--no-incompressible", action="store_true", help="skip the incompressible comparison")
    add_cluster_options(r, "the batches")
    r.add_argument(
        "--devices",
        type=int,
        default=0,
        help="in-process: JAX CPU devices, one batch on each at once with the fused solver (default 0: one per core; 1: one batch at a time)",
    )
    r.add_argument("--out", default="results/run", help="output folder (default results/run); rerun to resume")
    r.add_argument("--json", action="store_true", help="print summary.json")
    add_machine_options(r)
    r.set_defaults(func=cmd_run, loop_kernels=True)
