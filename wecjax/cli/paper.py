"""``wecjax table1`` (the paper's Table 1) and ``wecjax config`` (the parameter set with its units
and sources): the commands that print the machine without simulating it."""

from __future__ import annotations

import json

from ._inputs import UsageError, add_machine_options, body_file, machine, parameter_overrides, preset_overrides

# The rows of the paper's Table 1: cylinder half lengths L [m].
TABLE1_LENGTHS = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)


def cmd_table1(args) -> int:
    """``wecjax table1``."""
    from ..config import PAPER, reference_config
    from ..pto import stiffness_table

    overrides = parameter_overrides(args)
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
    """``wecjax config``."""
    from ..config import to_dict

    params = machine(args)
    table = to_dict(params)
    body = body_file(args)
    if body is not None:
        from ..radiation import fit_state_space

        for path in ("body.mass", "body.added_mass_inf", "body.hydrostatic_stiffness"):
            table[path]["source"] = f"from {body.path}"
        fit = fit_state_space(body.hydro(), int(params.body.radiation.order)).summary()
        for key, value in fit.items():
            if key != "order":
                table[f"body.radiation.{key}"] = {"value": float(value), "unit": "-", "source": f"the radiation fit to {body.path}"}
    preset, given = preset_overrides(args), parameter_overrides(args, with_preset=False)
    for path in preset.keys() | given.keys():
        if path in table:  # the reference's source no longer describes the value
            table[path]["source"] = "set on the command line" if path in given else f"preset {args.preset!r} (wecjax.presets)"
    if args.json:
        print(json.dumps(table, indent=1))
    else:
        for path, entry in table.items():
            print(f"{path:<32s} {entry['value']:>12.6g} {entry['unit']:<10s} {entry['source']}")
    return 0


def add_parsers(sub) -> None:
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

    c = sub.add_parser("config", help="the full reference parameter set with units and sources")
    c.add_argument("--json", action="store_true")
    add_machine_options(c)
    c.set_defaults(func=cmd_config)
