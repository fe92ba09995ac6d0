"""Fig. 6: excitation force on the sphere for Hs = 4.25 m, Tp = 9.5 s, 1050 <= t <= 1250 s.

Paper: within about +-2e6 N. A single realization's extremes are random, so this also prints
the Monte Carlo distribution of the 200 s maximum over 64 realizations, and the standard
deviation against the closed form sqrt(sum_i (a_i |F_exc(omega_i)|)^2 / 2).
"""

from _common import compare, outdir, parser

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import wecjax


def main():
    p = parser(__doc__)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    out = outdir(args.out)
    params = wecjax.reference_config()
    sea = wecjax.SeaState(hs=4.25, tp=9.5)
    t0, t1 = 1050.0, 1250.0
    keys = jax.random.split(jax.random.PRNGKey(args.seed), 64)
    excs = jax.vmap(lambda k: wecjax.sea_excitation(k, sea, params.body, t1, t0=t0))(keys)
    t = np.linspace(t0, t1, 4001)
    f = np.asarray(jax.vmap(lambda e: jax.vmap(e)(jnp.asarray(t)))(excs))
    waves = wecjax.realize(keys[0], sea)
    gain = np.interp(np.asarray(waves.omega), np.asarray(params.body.excitation_omega), np.asarray(params.body.excitation_gain))
    sigma = float(np.sqrt(np.sum((np.asarray(waves.amplitude) * gain) ** 2) / 2))
    peaks = np.max(np.abs(f), axis=1)
    print(compare("max |F_exc| over 200 s (realization 0)", peaks[0], 2e6, "N"))
    print(f"max |F_exc| over 200 s, 64 realizations: median {np.median(peaks):.3g} N, 5-95 % {np.percentile(peaks, 5):.3g}-{np.percentile(peaks, 95):.3g} N")
    print(f"std of F_exc: sampled {np.std(f):.4g} N, closed form {sigma:.4g} N")
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(t, f[0], lw=0.8)
    ax.set(xlabel="t [s]", ylabel="F [N]", ylim=(-2.5e6, 2.5e6), title="Fig. 6: excitation force, Hs = 4.25 m, Tp = 9.5 s")
    fig.tight_layout()
    fig.savefig(out / "fig6_excitation.png", dpi=120)
    print(f"wrote {out / 'fig6_excitation.png'}")


if __name__ == "__main__":
    main()
