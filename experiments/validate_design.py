"""Out-of-sample check of an optimised design: fresh realizations, long records, hard counts.

Reads the ``optimise.json`` that ``wecjax optimise --out DIR`` writes, and evaluates its
design and the reference on realizations the optimiser never saw (keys from
``PRNGKey(--seed)``, default 123), ``--realizations`` x ``--duration`` s with statistics from
``--t-start``, hard level counts, the same keys for both machines (common random numbers).
Prints both with 95 % intervals, and the paired differences (design - reference, per
realization) with their own 95 % intervals: a gain counts only if its interval excludes 0.
"""

import json
from pathlib import Path

from _common import parser

import jax
import jax.numpy as jnp
import numpy as np

import wecjax
from wecjax import design as dz
from wecjax import montecarlo as mc
from wecjax import wear


def per_realization(params, sea, keys, levels, settings):
    s = jax.device_get(mc.ensemble_statistics(params, sea, keys, jnp.asarray(levels), settings=settings))
    bore = np.asarray(wear.bore_wear_rate(s.pressure_at_crossings, s.time[:, None]))
    return {
        "bore_wear_peak": bore.max(axis=1),
        "ring_wear_rate": np.asarray(wear.ring_wear_rate(s.ring, s.time)),
        "mean_power": np.asarray(s.energy / s.time),
        "failed": int(np.sum(s.result != 0)),
        "profile": bore,
    }


OLD_NAMES = {
    "half_length": "cylinder.half_length",
    "volume": "cylinder.volume",
    "area_ratio": "cylinder.area_ratio",
    "valve_diameter": "valve.diameter",
    "generator_damping": "motor.generator_damping",
    "hp_precharge": "hp.precharge_pressure",
    "hp_gas_volume": "hp.gas_volume",
}


def main():
    p = parser(__doc__)
    p.add_argument("optimise_json", help="optimise.json from wecjax optimise --out")
    p.add_argument("--realizations", type=int, default=8)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--t-start", type=float, default=500.0)
    p.add_argument("--seed", type=int, default=123)
    args = p.parse_args()
    result = json.loads(Path(args.optimise_json).read_text())
    base = wecjax.reference_config()
    keep = result["settings"].get("keep")
    # Records written before design parameters were named by their dotted paths use short names.
    design = dz.Design.from_physical({OLD_NAMES.get(k, k): v for k, v in result["design"].items()}, keep=keep)
    params = dz.to_params(design, base)
    sea = wecjax.SeaState(result["settings"]["hs"], result["settings"]["tp"])
    settings = mc.StreamSettings(duration=args.duration, t_start=args.t_start, soft_width=None)
    levels = mc.default_levels(base, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.realizations)
    ref = per_realization(base, sea, keys, levels, settings)
    new = per_realization(params, sea, keys, levels, settings)
    print("design: " + ", ".join(f"{k} {v:.4g}" for k, v in result["design"].items()))
    print(
        f"out of sample: {args.realizations} fresh realizations (PRNGKey({args.seed})) x {args.duration:g} s, statistics from "
        f"{args.t_start:g} s, hard counts; failed: reference {ref['failed']}, design {new['failed']}"
    )
    target = result.get("power_target")
    for key, unit, scale in (("bore_wear_peak", "m/s", 1.0), ("ring_wear_rate", "m/s", 1.0), ("mean_power", "kW", 1e-3)):
        mr, _, hr = mc.confidence_interval(ref[key])
        mn, _, hn = mc.confidence_interval(new[key])
        md, _, hd = mc.confidence_interval(new[key] - ref[key])
        verdict = "significant" if abs(md) > hd else "not significant"
        print(
            f"  {key:15s}: reference {mr * scale:.4g} +- {hr * scale:.2g}, design {mn * scale:.4g} +- {hn * scale:.2g} {unit}; "
            f"paired difference {md / mr:+.1%} +- {hd / mr:.1%} ({verdict})"
        )
    if target is not None:
        print(f"  power target (from the optimisation): {target / 1e3:.1f} kW; design mean power {np.mean(new['mean_power']) / 1e3:.1f} kW")
    # The peak of the mean profile (what the main job reports), not only the mean of peaks.
    print(
        f"  peak of the ensemble-mean bore profile: reference {ref['profile'].mean(0).max():.4g}, design {new['profile'].mean(0).max():.4g} m/s "
        f"({new['profile'].mean(0).max() / ref['profile'].mean(0).max() - 1:+.1%})"
    )


if __name__ == "__main__":
    main()
