"""The files of a site study (:func:`wecjax.site.run_site`): results.nc and the figures.

The figures are the field's capture-width-matrix look: the occurrence, each bin's share of the
bore wear and of the energy as Hm0 x Te heat maps (0.5 m by 1 s bins; sea states not on such a
grid, e.g. clusters, are summed into the bin they fall in), and the annual bore-wear profile.
"""

from __future__ import annotations

import json

import numpy as np

__all__ = ["write_netcdf", "plots", "bin_grid"]


def write_netcdf(path, summary: dict, results: dict, states, settings) -> None:
    import dataclasses

    import xarray as xr

    levels = np.asarray(summary["levels"])
    n = len(states)
    per = np.zeros((n, levels.size))
    per_ci = np.zeros((n, levels.size))
    for i, r in results.items():
        per[i], per_ci[i] = r["bore_wear_rate"], r["bore_wear_rate_ci"]
    rows = summary["sea_states"]
    data = {
        "annual_bore_wear_rate": ("level", np.asarray(summary["annual_bore_wear_rate"])),
        "annual_bore_wear_rate_ci": ("level", np.asarray(summary["annual_bore_wear_rate_ci"])),
        "bore_wear_rate": (("sea_state", "level"), per),
        "bore_wear_rate_ci": (("sea_state", "level"), per_ci),
    }
    for key in ("hm0", "te", "tp", "weight", "mean_power", "ring_wear_rate", "share_of_bore_wear", "share_of_energy"):
        data[key] = ("sea_state", np.array([row.get(key, np.nan) for row in rows], float))
    data["cut_out"] = ("sea_state", np.array([row["cut_out"] for row in rows]))
    ds = xr.Dataset(data, coords={"level": levels, "sea_state": np.arange(n)})
    ds.attrs["settings"] = json.dumps(dataclasses.asdict(settings), default=list)
    ds.attrs["units"] = (
        "level m; annual_bore_wear_rate m/yr; bore_wear_rate m/s; hm0 m; te, tp s; mean_power W; ring_wear_rate m/s; shares and weight fractions"
    )
    ds.to_netcdf(path, engine="h5netcdf")


def bin_grid(hm0, te, values, hm0_width: float = 0.5, te_width: float = 1.0):
    """(Hm0 bin edges, Te bin edges, values summed per bin [Hm0 x Te])."""
    hm0, te, values = (np.asarray(a, float) for a in (hm0, te, values))
    h_edges = np.arange(0.0, np.floor(hm0.max() / hm0_width) * hm0_width + 2 * hm0_width, hm0_width)
    t_edges = np.arange(np.floor(te.min() / te_width) * te_width, np.floor(te.max() / te_width) * te_width + 2 * te_width, te_width)
    grid, _, _ = np.histogram2d(hm0, te, bins=(h_edges, t_edges), weights=values)
    return h_edges, t_edges, grid


def plots(out, summary: dict, states) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["sea_states"]
    hm0 = [r["hm0"] for r in rows]
    te = [r["te"] for r in rows]
    panels = (
        ("occurrence [%]", [100 * r["weight"] for r in rows]),
        ("share of bore wear at the peak level [%]", [100 * r["share_of_bore_wear"] for r in rows]),
        ("share of energy [%]", [100 * r["share_of_energy"] for r in rows]),
    )
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), sharey=True)
    for ax, (title, values) in zip(axes, panels):
        h_edges, t_edges, grid = bin_grid(hm0, te, values)
        shown = np.where(grid > 0, grid, np.nan)
        image = ax.pcolormesh(t_edges, h_edges, shown, cmap="viridis")
        for a in range(grid.shape[0]):
            for b in range(grid.shape[1]):
                if grid[a, b] > 0:
                    ax.text(
                        0.5 * (t_edges[b] + t_edges[b + 1]),
                        0.5 * (h_edges[a] + h_edges[a + 1]),
                        f"{grid[a, b]:.1f}",
                        ha="center",
                        va="center",
                        fontsize=6,
                        color="w",
                    )
        fig.colorbar(image, ax=ax)
        ax.set(title=title, xlabel="Te [s]")
    if summary.get("cut_out_hs") is not None:
        for ax in axes:
            ax.axhline(summary["cut_out_hs"], color="r", lw=1)
    axes[0].set_ylabel("Hm0 [m]")
    fig.tight_layout()
    fig.savefig(out / "site_matrices.png", dpi=120)
    plt.close(fig)
    levels = np.asarray(summary["levels"])
    m = 1e6 * np.asarray(summary["annual_bore_wear_rate"])
    h = 1e6 * np.asarray(summary["annual_bore_wear_rate_ci"])
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(levels, m)
    ax.fill_between(levels, m - h, m + h, alpha=0.3)
    ax.set(
        xlabel="X [m]",
        ylabel="annual bore wear [um/yr]",
        title=f"Annual bore wear at the site ({summary['n_sea_states']} sea states; peak {m.max():.3g} um/yr at X = {summary['peak_position']:.2f} m)",
    )
    fig.tight_layout()
    fig.savefig(out / "annual_wear_profile.png", dpi=120)
    plt.close(fig)
