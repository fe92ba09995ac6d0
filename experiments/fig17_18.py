"""Figs. 17-18: velocity zero-crossing rate and mean sealed pressure against the cylinder half
length L (fixed V) and against the volume V (fixed L = 2.5 m), Hs = 1.5 m, Tp = 9.5 s.

Paper: the zero-crossing rate falls with L (~0.5-2 1/s) and the mean pressure rises with L
(~5-10 MPa); likewise across V. The paper keeps the optimum machinery force F_m,opt fixed;
here wecjax.config.cylinder_variant(L, V, keep="force") scales the generator resistance by
(A_p,ref / A_p)^2 and the HP pressures by A_p,ref / A_p, so the force level A_p Delta_P stays
that of the reference cylinder.
"""

from _common import outdir, parser
from _study import ensemble

import matplotlib.pyplot as plt
import numpy as np

from wecjax.config import cylinder_variant


def main():
    p = parser(__doc__)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=1500.0)
    args = p.parse_args()
    out = outdir(args.out)
    lengths = [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
    volumes = [0.08, 0.10053, 0.12, 0.16, 0.2]
    rows = {"L": [], "V": []}
    for kind, values in (("L", lengths), ("V", volumes)):
        for value in values:
            params = cylinder_variant(value, keep="force") if kind == "L" else cylinder_variant(2.5, value, keep="force")
            params = params if kind == "V" else params
            # At Hs = 1.5 m the HP pressure settles near 7.5 MPa x A_p,ref / A_p: start there.
            from wecjax.config import reference_config

            ratio = float(reference_config().cylinder.piston_area / params.cylinder.piston_area)
            params = cylinder_variant(value if kind == "L" else 2.5, 2 * 3.141592653589793 * 0.08**2 * 2.5 if kind == "L" else value,
                                      keep="force", hp__initial_pressure=7.5e6 * ratio, hp__precharge_pressure=5e6 * ratio)
            r = ensemble(params, 1.5, realizations=args.realizations, duration=args.duration, t_start=args.duration / 3)
            rows[kind].append((value, r["velocity_zero_crossing_rate"], r["velocity_zero_crossing_rate_ci"], r["mean_cylinder_pressure"], r["mean_power"], r["n_failed"]))
            print(f"{kind} = {value:.4g}: velocity zero crossings {r['velocity_zero_crossing_rate']:.3f} +- {r['velocity_zero_crossing_rate_ci']:.2g} 1/s, "
                  f"mean sealed pressure {r['mean_cylinder_pressure'] / 1e6:.2f} MPa, power {r['mean_power'] / 1e3:.1f} kW"
                  + (f", {r['n_failed']} failed" if r["n_failed"] else ""), flush=True)
    for kind, paper in (("L", "falls with L (0.5-2 1/s); pressure rises with L (5-10 MPa)"), ("V", "falls with V; pressure rises with V (6-10 MPa)")):
        a = np.array([row[:5] for row in rows[kind]])
        zc_trend = "falls" if np.all(np.diff(a[:, 1]) < 0) else ("mostly falls" if a[-1, 1] < a[0, 1] else "does not fall")
        p_trend = "rises" if np.all(np.diff(a[:, 3]) > 0) else ("mostly rises" if a[-1, 3] > a[0, 3] else "does not rise")
        print(f"against {kind}: zero-crossing rate {zc_trend} ({a[:, 1].min():.2f}-{a[:, 1].max():.2f} 1/s), mean pressure {p_trend} "
              f"({a[:, 3].min() / 1e6:.1f}-{a[:, 3].max() / 1e6:.1f} MPa); paper: {paper}")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, kind, label in ((axes[0], "L", "L [m]"), (axes[1], "V", "V [m^3]")):
        a = np.array([row[:5] for row in rows[kind]])
        ax.errorbar(a[:, 0], a[:, 1], yerr=a[:, 2], fmt="o-", label="zero-crossing rate")
        ax.set(xlabel=label, ylabel="velocity zero-crossing rate [1/s]")
        ax2 = ax.twinx()
        ax2.plot(a[:, 0], a[:, 3], "s--r", label="mean pressure")
        ax2.set_ylabel("mean sealed pressure [Pa]")
    axes[0].set_title("Fig. 17 (Hs = 1.5 m)")
    axes[1].set_title("Fig. 18 (Hs = 1.5 m, L = 2.5 m)")
    fig.tight_layout()
    fig.savefig(out / "fig17_18_sweeps.png", dpi=120)
    print(f"wrote {out / 'fig17_18_sweeps.png'}")


if __name__ == "__main__":
    main()
