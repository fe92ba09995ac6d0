"""Figs. 17-18: velocity zero-crossing rate and mean sealed pressure against the cylinder half
length L (fixed V) and against the volume V (fixed L = 2.5 m), Hs = 1.5 m, Tp = 9.5 s.

Paper: the zero-crossing rate falls with L (~0.5-2 1/s) and the mean pressure rises with L
(~5-10 MPa). For V the paper gives no trend in words, only "the same path" of analysis: at
fixed force a larger piston area (larger V) means a lower pressure and a stiffer oil spring. The paper keeps the optimum machinery force F_m,opt fixed;
here wecjax.config.cylinder_variant(L, V, keep="force") scales the generator resistance by
(A_p,ref / A_p)^2 and the HP pressures by A_p,ref / A_p, so the force level A_p Delta_P stays
that of the reference cylinder.
"""

from _common import outdir, parser
from _study import ensemble

import matplotlib.pyplot as plt
import numpy as np

from wecjax.config import REFERENCE_VOLUME, cylinder_variant, reference_config


def main():
    p = parser(__doc__)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=1500.0)
    args = p.parse_args()
    out = outdir(args.out)
    lengths = [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
    volumes = [0.08, REFERENCE_VOLUME, 0.12, 0.16, 0.2]
    rows = {"L": [], "V": []}
    for kind, values in (("L", lengths), ("V", volumes)):
        for value in values:
            length, volume = (value, REFERENCE_VOLUME) if kind == "L" else (2.5, value)
            # At Hs = 1.5 m the reference's HP pressure settles near 7.5 MPa; start the variant at
            # that scaled by A_p,ref / A_p, with the pre-charge below it.
            ratio = 2.0 * length * float(reference_config().cylinder.piston_area) / volume
            params = cylinder_variant(length, volume, keep="force", overrides={"hp.initial_pressure": 7.5e6 * ratio, "hp.precharge_pressure": 5e6 * ratio})
            r = ensemble(params, 1.5, realizations=args.realizations, duration=args.duration, t_start=args.duration / 3)
            rows[kind].append(
                (value, r["velocity_zero_crossing_rate"], r["velocity_zero_crossing_rate_ci"], r["mean_cylinder_pressure"], r["mean_power"], r["n_failed"])
            )
            print(
                f"{kind} = {value:.4g}: velocity zero crossings {r['velocity_zero_crossing_rate']:.3f} +- {r['velocity_zero_crossing_rate_ci']:.2g} 1/s, "
                f"mean sealed pressure {r['mean_cylinder_pressure'] / 1e6:.2f} MPa, power {r['mean_power'] / 1e3:.1f} kW"
                + (f", {r['n_failed']} failed" if r["n_failed"] else ""),
                flush=True,
            )
    for kind, paper in (
        ("L", "falls with L (0.5-2 1/s); pressure rises with L (5-10 MPa)"),
        (
            "V",
            "Fig. 18's axes span 0.75-1.25 1/s and 6-10 MPa; its text says to read it 'the same path as Fig. 17', i.e. through A_p, "
            "which grows with V: zero crossings should then rise and pressure fall with V",
        ),
    ):
        a = np.array([row[:5] for row in rows[kind]])

        def trend(y):
            d = np.diff(y)
            return "rises" if np.all(d > 0) else "falls" if np.all(d < 0) else "is not monotone"

        zc_trend, p_trend = trend(a[:, 1]), trend(a[:, 3])
        print(
            f"against {kind}: zero-crossing rate {zc_trend} ({a[:, 1].min():.2f}-{a[:, 1].max():.2f} 1/s), mean pressure {p_trend} "
            f"({a[:, 3].min() / 1e6:.1f}-{a[:, 3].max() / 1e6:.1f} MPa); paper: {paper}"
        )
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
