"""Is there a cylinder length with minimum bore wear? A sweep over L at fixed volume.

The paper's claim (Section 4, Fig. 17): the crossing rate falls with L while the sealed
pressure rises with L (at fixed machinery force), so the bore wear k P kappa t_R has a minimum.
This script sweeps L with wecjax.config.cylinder_variant(L, keep="force") and prints the Monte
Carlo bore wear peak, ring wear and power with 95 % intervals (hard counts, same keys for every
L). The gradient-descent half of issue 4, item 5a, is still to be written.
"""

from _common import outdir, parser
from _study import ensemble

import matplotlib.pyplot as plt
import numpy as np

from wecjax.config import REFERENCE_VOLUME, cylinder_variant, reference_config


def main():
    p = parser(__doc__)
    p.add_argument("--hs", type=float, default=4.25)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--lengths", type=float, nargs="+", default=[1.5, 2.0, 2.5, 3.0, 3.5])
    args = p.parse_args()
    out = outdir(args.out)
    ap_ref = float(reference_config().cylinder.piston_area)
    rows = []
    for length in args.lengths:
        ratio = 2.0 * length * ap_ref / REFERENCE_VOLUME
        params = cylinder_variant(length, keep="force")
        r = ensemble(params, args.hs, realizations=args.realizations, duration=args.duration, t_start=args.duration / 3)
        k = int(np.argmax(r["bore_wear_rate"]))
        rows.append((length, r["bore_wear_rate"][k], r["bore_wear_rate_ci"][k], r["ring_wear_rate"], r["ring_wear_rate_ci"], r["mean_power"]))
        print(f"L = {length:.2f} m (A_p x {1 / ratio:.2f}): bore wear peak {r['bore_wear_rate'][k]:.4g} +- {r['bore_wear_rate_ci'][k]:.2g} m/s "
              f"at X = {r['levels'][k]:+.2f} m, ring {r['ring_wear_rate']:.4g} m/s, power {r['mean_power'] / 1e3:.1f} kW, "
              f"velocity reversals {r['velocity_zero_crossing_rate']:.2f} 1/s, mean pressure {r['mean_cylinder_pressure'] / 1e6:.1f} MPa"
              + (f", {r['n_failed']} failed" if r["n_failed"] else ""), flush=True)
    a = np.array(rows)
    best = int(np.argmin(a[:, 1]))
    interior = 0 < best < len(rows) - 1
    print(f"lowest bore wear peak at L = {a[best, 0]:.2f} m ({'an interior minimum' if interior else 'at the end of the sweep: no interior minimum found'})")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.errorbar(a[:, 0], a[:, 1], yerr=a[:, 2], fmt="o-")
    ax.set(xlabel="half length L [m] (fixed V, constant machinery force)", ylabel="bore wear peak [m/s]", title=f"Hs = {args.hs} m")
    fig.tight_layout()
    fig.savefig(out / "optimum_size.png", dpi=120)
    print(f"wrote {out / 'optimum_size.png'}")


if __name__ == "__main__":
    main()
