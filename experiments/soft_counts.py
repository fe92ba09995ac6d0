"""Soft (differentiable) crossing counts converge to the hard counts as the width shrinks.

One compressible realization (Hs = 4.25 m, L = 2.5 m), sampled every 0.01 s as the streaming
statistics sample it; soft counts sum_k |sigma((x_{k+1} - c)/w) - sigma((x_k - c)/w)| for
w = 0.1 m ... 1e-4 m against the hard counts, per level and summed over the bore.
"""

from _common import outdir, parser

import jax
import matplotlib.pyplot as plt
import numpy as np

import wecjax
from wecjax import crossings, montecarlo


def main():
    p = parser(__doc__)
    p.add_argument("--t1", type=float, default=400.0)
    args = p.parse_args()
    out = outdir(args.out)
    params = wecjax.reference_config()
    exc = wecjax.sea_excitation(jax.random.PRNGKey(0), wecjax.SeaState(4.25, 9.5), params.body, args.t1)
    sol = wecjax.simulate(params, exc, t1=args.t1, save_dt=0.01).raise_for_status()
    x = np.asarray(sol.state("X"))[np.asarray(sol.ts) >= args.t1 / 4]
    levels = montecarlo.default_levels(params, 0.02)
    hard = np.asarray(crossings.hard_crossings(x, levels))
    widths = [1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4]
    print(f"hard crossings over {levels.size} levels: {hard.sum():.0f}")
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(levels, hard, "k-", lw=2, label="hard")
    for w in widths:
        soft = np.asarray(crossings.soft_crossings(x, levels, w))
        err = np.abs(soft - hard)
        print(
            f"width {w:7.1e} m: total soft {soft.sum():9.2f}, max |soft - hard| per level {err.max():6.3f}, total relative error {abs(soft.sum() - hard.sum()) / hard.sum():.2e}"
        )
        if w in (1e-1, 1e-2, 1e-3):
            ax.plot(levels, soft, label=f"soft, w = {w:g} m")
    ax.set(xlabel="level X [m]", ylabel="crossings", title="Soft vs hard crossing counts")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "soft_counts.png", dpi=120)
    print(f"wrote {out / 'soft_counts.png'}")


if __name__ == "__main__":
    main()
