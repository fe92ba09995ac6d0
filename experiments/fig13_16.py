"""Figs. 13-16: crossing rate kappa(X), bore wear rate and their compressible/incompressible
difference at Hs = 4.25 m, Tp = 9.5 s, L = 2.5 m, statistics over 500-1500 s.

Paper: kappa of 0.05-0.2 1/s over |X| <= 1.5 m, compressible > incompressible mostly near
X = 0; bore wear rate at X = -0.02 m 1.58e-14 (compressible) vs 1.07e-14 m/s (incompressible);
relative difference up to ~50 % near mid-stroke. Reads the main job's output folder
(``wecjax run``'s results.nc) if given with --from, else runs a Monte Carlo study itself.
Also prints how the confidence interval narrows with the number of realizations.
"""

from _common import outdir, parser

import matplotlib.pyplot as plt
import numpy as np
import xarray as xr

from wecjax.study import StudySettings, run_study


def main():
    p = parser(__doc__)
    p.add_argument("--from", dest="source", help="a `wecjax run` output folder to read instead of running")
    p.add_argument("--realizations", type=int, default=16)
    args = p.parse_args()
    out = outdir(args.out)
    folder = args.source
    if folder is None:
        folder = str(out / "fig13_16_study")
        run_study(StudySettings(realizations=args.realizations), folder, progress=print)
    ds = xr.open_dataset(f"{folder}/results.nc", engine="h5netcdf")
    x = ds["level"].values
    kc, ki = ds["crossing_rate_compressible"].values, ds["crossing_rate_incompressible"].values
    wc, wi = ds["bore_wear_rate_compressible"].values, ds["bore_wear_rate_incompressible"].values
    cc, ci = ds["bore_wear_rate_ci_compressible"].values, ds["bore_wear_rate_ci_incompressible"].values
    inner = np.abs(x) <= 1.5
    k = int(np.argmin(np.abs(x + 0.02)))
    rel = 100 * (wc - wi) / wi
    print(
        f"crossing rate over |X| <= 1.5 m: compressible {kc[inner].min():.3f}-{kc[inner].max():.3f} 1/s, "
        f"incompressible {ki[inner].min():.3f}-{ki[inner].max():.3f} 1/s (paper 0.05-0.2)"
    )
    print(
        f"bore wear at X = {x[k]:.2f} m: compressible {wc[k]:.3g} +- {cc[k]:.2g} m/s (paper 1.58e-14), "
        f"incompressible {wi[k]:.3g} +- {ci[k]:.2g} m/s (paper 1.07e-14)"
    )
    print(f"ratio compressible/incompressible at X = {x[k]:.2f}: ours {wc[k] / wi[k]:.3f}, paper {1.58 / 1.07:.3f}")
    print(f"relative wear difference over |X| <= 0.5 m: {rel[np.abs(x) <= 0.5].min():+.1f} to {rel[np.abs(x) <= 0.5].max():+.1f} % (paper: up to ~+50 %)")
    per = ds["bore_wear_rate_per_realization_compressible"].values[:, k]
    print("CI half-width (95 %) of the bore wear rate at X = -0.02 m against the number of realizations:")
    from wecjax.montecarlo import confidence_interval

    n = 2
    while n <= per.size:
        m, sd, half = confidence_interval(per[:n])
        print(f"  n = {n:3d}: mean {m:.4g} m/s, CI half-width {half:.3g} m/s ({half / m:.1%}); sd/sqrt(n) {sd / np.sqrt(n):.3g}")
        n *= 2
    fig, axes = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    axes[0].plot(x, ki, "o", ms=3, label="incompressible oil")
    axes[0].plot(x, kc, "s", ms=3, label="compressible oil")
    axes[0].set(ylabel="crossing rate [1/s]", title="Fig. 14")
    axes[1].errorbar(x, wi, yerr=ci, fmt="o", ms=2, label="incompressible oil")
    axes[1].errorbar(x, wc, yerr=cc, fmt="s", ms=2, label="compressible oil")
    axes[1].plot([-0.02, -0.02], [1.07e-14, 1.58e-14], "k*", ms=10, label="paper at X = -0.02 m")
    axes[1].set(ylabel="wear rate [m/s]", title="Fig. 15")
    axes[2].plot(x, rel)
    axes[2].set(xlabel="X [m]", ylabel="wear difference [%]", title="Fig. 16")
    for a in axes[:2]:
        a.legend()
    fig.tight_layout()
    fig.savefig(out / "fig13_16_wear.png", dpi=120)
    print(f"wrote {out / 'fig13_16_wear.png'}")


if __name__ == "__main__":
    main()
