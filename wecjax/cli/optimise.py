"""``wecjax optimise``: gradient-based design for lower bore wear at no less than a target power,
in one sea state (:func:`wecjax.design.design_study`) or over a site
(:func:`wecjax.site_design.site_design_study`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .. import defaults
from ._inputs import UsageError, add_machine_options, add_site_inputs, add_spectrum_options, finite, machine, site_sea_states


def _optimise_solver(differentiation: str = "forward"):
    """The fused solver preset ``wecjax optimise`` uses for this differentiation mode."""
    from ..fused import presets

    return presets.OPTIMISE_REVERSE if differentiation == "reverse" else presets.OPTIMISE


def cmd_optimise(args) -> int:
    """``wecjax optimise``."""
    from ..design import DESIGN_BOUNDS, design_study
    from ..montecarlo import StreamSettings
    from ..site_design import REVERSE_FROM
    from ..waves import SeaState

    if args.iterations < 0 or args.realizations < 1:
        raise UsageError("--iterations must be >= 0 and --realizations >= 1")
    site = args.sea_states or args.scatter or args.ndbc
    if not site and (args.elasticities or args.cut_out_hs is not None):
        raise UsageError("--elasticities and --cut-out-hs need a site (--sea-states, --scatter or --ndbc)")
    if args.elasticities and args.realizations % 4:
        raise UsageError(f"--elasticities splits the realizations into 4 groups: --realizations must be a multiple of 4, got {args.realizations}")
    params = machine(args)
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
        from ..site_design import site_design_study

        result = site_design_study(params, site_sea_states(args), cut_out_hs=args.cut_out_hs, elasticities=args.elasticities, **common)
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
    """The design parameters' dotted paths, for the help text."""
    from ..design import DESIGN_BOUNDS

    return list(DESIGN_BOUNDS)


def add_parser(sub) -> None:
    o = sub.add_parser(
        "optimise",
        help="gradient-based design for lower bore wear at no less than a target power (one sea state, "
        "or a site's lifetime wear with --sea-states, --scatter or --ndbc)",
    )
    d = defaults.OPTIMISE
    add_spectrum_options(o)
    add_site_inputs(o, required=False)
    o.add_argument(
        "--elasticities",
        action="store_true",
        help="with a site: d log J / d log p of the reference design for every free parameter, with 95 %% intervals "
        "(4 groups of realizations; --realizations a multiple of 4)",
    )
    o.add_argument("--hs", type=finite("--hs"), default=d["hs"], help=f"significant wave height [m], without a site (default {d['hs']:g})")
    o.add_argument("--tp", type=finite("--tp"), default=d["tp"], help=f"peak period [s], without a site (default {d['tp']:g})")
    o.add_argument("--realizations", type=int, default=d["realizations"], help=f"sea realizations (common random numbers; default {d['realizations']})")
    o.add_argument("--seed", type=int, default=d["seed"], help=f"PRNG seed (default {d['seed']})")
    o.add_argument(
        "--iterations", type=int, default=d["iterations"], help=f"Adam steps (default {d['iterations']}); 0 evaluates the starting design without a gradient"
    )
    o.add_argument("--lr", type=finite("--lr"), default=d["lr"], help=f"Adam learning rate in the design coordinates (default {d['lr']:g})")
    o.add_argument("--duration", type=finite("--duration"), default=d["duration"], help=f"simulated time per realization [s] (default {d['duration']:g})")
    o.add_argument("--t-start", dest="t_start", type=finite("--t-start"), default=d["t_start"], help=f"statistics start [s] (default {d['t_start']:g})")
    o.add_argument("--chunk", type=finite("--chunk"), default=d["chunk"], help=f"streaming chunk [s] (default {d['chunk']:g})")
    o.add_argument(
        "--soft-width", type=finite("--soft-width"), default=d["soft_width"], help=f"smoothing width of the soft counts [m] (default {d['soft_width']:g})"
    )
    o.add_argument(
        "--power-fraction",
        type=finite("--power-fraction"),
        default=d["power_fraction"],
        help=f"target power as a fraction of the reference's (default {d['power_fraction']:g})",
    )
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
        type=finite("--ring-weight"),
        default=d["ring_weight"],
        help=f"weight of the normalised ring wear in the objective (default {d['ring_weight']:g})",
    )
    o.add_argument(
        "--solver",
        choices=("fused", "diffrax"),
        default=d["solver"],
        help="fused (default): the fused ensemble solver, gradient as --gradient says; diffrax: vmapped "
        "diffrax Kvaerno3 solves, gradient by reverse mode (several times slower)",
    )
    o.add_argument(
        "--gradient",
        choices=("auto", "forward", "reverse"),
        default=d["gradient"],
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
    add_machine_options(o)
    o.set_defaults(func=cmd_optimise, loop_kernels=True)
