"""What the ``wecjax`` commands share: the error a user can act on, the machine and the sea
states from the command line, the --config TOML file, the Dask client, and the option groups
that several commands take."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .. import defaults
from ..presets import PRESETS


class UsageError(Exception):
    """Bad input: ``main`` prints it as one line naming what is wrong and exits with status 2."""


def finite(name):
    """An argparse type: a finite float, or an error naming the option ``name``."""

    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        return value

    return parse


def preset_overrides(args) -> dict:
    """The --preset machine's overrides {dotted path: value} (empty without --preset)."""
    from ..config import preset

    name = getattr(args, "preset", None)
    return {} if name is None else dict(preset(name))


def parameter_overrides(args, *, with_preset: bool = True) -> dict:
    """--preset's overrides, then the --set PATH=VALUE pairs (which win), {dotted path: value}."""
    out = preset_overrides(args) if with_preset else {}
    for item in getattr(args, "set", None) or []:
        if "=" not in item:
            raise UsageError(f"--set expects PATH=VALUE (e.g. motor.generator_damping=15), got {item!r}")
        path, value = item.split("=", 1)
        try:
            out[path.strip()] = finite(path.strip())(value)
        except argparse.ArgumentTypeError as err:
            raise UsageError(f"--set {err}") from None
    return out


def body_file(args):
    """--body FILE.nc (with --drop-frequencies, --max-frequency) as a BodyFile, or None."""
    from ..config import BodyFile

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


def machine(args):
    """The machine the options name: the reference, --preset, --length, --volume, --set, --body."""
    from ..config import reference_config

    kwargs = {"overrides": parameter_overrides(args), "body": body_file(args)}
    if getattr(args, "length", None) is not None:
        kwargs["half_length"] = args.length
    if getattr(args, "volume", None) is not None:
        kwargs["volume"] = args.volume
    try:
        return reference_config(**kwargs)
    except KeyError as err:
        raise UsageError(str(err.args[0])) from None


# The --config keys whose values are words, with the words allowed.
TEXT_OPTIONS = {"solver": ("fused", "diffrax"), "spectrum": ("bretschneider", "jonswap"), "model": ("compressible", "incompressible")}


def toml_number(key: str, value, path) -> float:
    """A TOML value that must be a finite number, or a UsageError naming the key and the file."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise UsageError(f"{key} in {path} must be a finite number, got {value!r}")
    return value


def options(args, table: dict) -> tuple[dict, dict]:
    """A command's options and parameter overrides {dotted path: value}: its defaults ``table``
    (:mod:`wecjax.defaults`), then the
    --config TOML file's keys and [parameters] table, then the command line (--preset's
    overrides first, then the file's, then --set's and the named options')."""
    import tomllib

    opts = dict(table)
    overrides = preset_overrides(args)
    if getattr(args, "config", None):
        try:
            given = tomllib.loads(Path(args.config).read_text())
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise UsageError(f"cannot read --config {args.config}: {err}") from None
        for key, value in given.items():
            name = key.replace("-", "_")
            if key == "parameters":
                if not isinstance(value, dict):
                    raise UsageError(f"[parameters] in {args.config} must be a table of dotted paths and numbers")
                for k, v in value.items():
                    overrides[k] = toml_number(f"parameters.{k}", v, args.config)
            elif name in opts:
                if name in TEXT_OPTIONS:
                    if value not in TEXT_OPTIONS[name]:
                        raise UsageError(f"{key} in {args.config} must be one of {list(TEXT_OPTIONS[name])}, got {value!r}")
                    opts[name] = value
                else:
                    opts[name] = toml_number(key, value, args.config)
            else:
                raise UsageError(f"unknown key {key!r} in {args.config}; known: {sorted(opts)} and a [parameters] table")
    for key in opts:
        if getattr(args, key, None) is not None:
            opts[key] = getattr(args, key)
    overrides.update(parameter_overrides(args, with_preset=False))
    return opts, overrides


def add_cluster_options(q, work: str) -> None:
    """--workers, --scheduler and --pin, which :func:`dask_client` reads; ``work`` names what the
    Dask workers run (e.g. "the batches")."""
    q.add_argument("--workers", type=int, help=f"run {work} on a local Dask cluster of this many worker processes (0: one per core)")
    q.add_argument("--scheduler", help=f"run {work} on an existing Dask cluster, e.g. tcp://host:8786")
    q.add_argument(
        "--pin",
        dest="pin",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with --workers: pin each worker process to its own CPU (see wecjax.cluster); default: only when the workers take every CPU",
    )


def dask_client(args):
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


def site_sea_states(args):
    """The --sea-states, --scatter or --ndbc input as SeaStates (warnings, e.g. weights normalised, on stderr)."""
    import warnings

    from .. import ndbc, seastates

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


def add_spectrum_options(q, default=True):
    """--spectrum and --gamma (with their defaults unless ``default`` is False: a TOML file may give them)."""
    spectrum, gamma = defaults.RUN["spectrum"], defaults.RUN["gamma"]
    q.add_argument("--spectrum", choices=TEXT_OPTIONS["spectrum"], default=spectrum if default else None, help=f"wave spectrum (default {spectrum})")
    q.add_argument("--gamma", type=finite("--gamma"), default=gamma if default else None, help=f"JONSWAP peak enhancement factor (default {gamma:g})")


def add_site_inputs(q, required):
    """A site's sea states: --sea-states, --scatter or --ndbc, and how to read them."""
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
    q.add_argument("--cut-out-hs", dest="cut_out_hs", type=finite("--cut-out-hs"), help="Hm0 [m] above which the machine is locked (default: never)")


def add_machine_options(q):
    """The machine: --length, --volume, --set, --body and its options, --preset."""
    q.add_argument("--length", type=finite("--length"), help=f"cylinder half length L [m] (default {defaults.RUN['length']:g})")
    q.add_argument("--volume", type=finite("--volume"), help="cylinder volume V = 2 A_p L [m^3] (default 0.100531, the reference's at any L: the bore follows)")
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
    q.add_argument("--max-frequency", type=finite("--max-frequency"), help="with --body: drop the table above this [rad/s]")
    q.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="start from a named machine instead of the reference: "
        + "; ".join(f"{k}: {v['description']}" for k, v in PRESETS.items())
        + " (the options above and --set override it)",
    )
