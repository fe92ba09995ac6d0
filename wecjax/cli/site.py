"""``wecjax site``: lifetime wear at a site, a Monte Carlo study in every sea state of a scatter
diagram, sea-state list or NDBC record, weighted by occurrence (:func:`wecjax.site.run_site`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .. import defaults
from ._inputs import (
    UsageError,
    add_cluster_options,
    add_machine_options,
    add_site_inputs,
    add_spectrum_options,
    body_file,
    dask_client,
    finite,
    options,
    site_sea_states,
)


def cmd_site(args) -> int:
    """``wecjax site``."""
    from ..site import SiteError, SiteSettings, run_site

    opts, overrides = options(args, defaults.SITE)
    args.spectrum, args.gamma = opts["spectrum"], opts["gamma"]  # the sea states' shape, for site_sea_states
    if args.gamma < 1:
        raise UsageError(f"--gamma must be >= 1, got {args.gamma}")
    states = site_sea_states(args)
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
            body=body_file(args),
        )
        settings.params()  # validate before any long work
    except SiteError as err:
        raise UsageError(str(err)) from None
    except KeyError as err:
        raise UsageError(str(err.args[0])) from None
    client = dask_client(args)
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


def add_parser(sub) -> None:
    si = sub.add_parser("site", help="lifetime wear at a site: Monte Carlo wear in every sea state, weighted by occurrence (resumable)")
    add_site_inputs(si, required=True)
    add_spectrum_options(si, default=False)
    d = defaults.SITE
    si.add_argument("--realizations", type=int, help=f"realizations per sea state (default {d['realizations']})")
    si.add_argument("--duration", type=finite("--duration"), help=f"simulated time per realization [s] (default {d['duration']:g})")
    si.add_argument("--t-start", dest="t_start", type=finite("--t-start"), help=f"statistics start [s] (default {d['t_start']:g})")
    si.add_argument("--chunk", type=finite("--chunk"), help=f"streaming chunk [s] (default {d['chunk']:g})")
    si.add_argument("--seed", type=int, help=f"master seed; sea state s uses fold_in(PRNGKey(seed), s) (default {d['seed']})")
    si.add_argument(
        "--wear-limit",
        type=finite("--wear-limit"),
        help=f"bore wear depth [m] that ends the cylinder's life (default {d['wear_limit']:g}: the H9 tolerance of the 160 mm bore)",
    )
    si.add_argument("--model", choices=("compressible", "incompressible"), help=f"oil model (default {d['model']})")
    si.add_argument("--config", help="TOML file: any of these options as keys, and a [parameters] table of dotted paths")
    add_cluster_options(si, "the sea states")
    si.add_argument("--devices", type=int, default=0, help="JAX CPU devices sharing each sea state's realizations (default 0: one per core)")
    si.add_argument("--out", default="results/site", help="output folder (default results/site); rerun to resume")
    si.add_argument("--json", action="store_true", help="print summary.json")
    add_machine_options(si)
    si.set_defaults(func=cmd_site, loop_kernels=True)
