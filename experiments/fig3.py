"""Fig. 3: the radiation impulse response K(t) of the r = 5 m hemisphere and its state-space fit.

Paper (WAMIT): peak ~1.1e5 kg/s^2 at t = 0, negative lobe to ~-4e4 near 2 s, decayed by ~10 s;
a 6th-order state space on top. Ours: Hulme's (1982) damping, the ERA fit of wecjax.radiation.
"""

from _common import compare, outdir, parser

import matplotlib.pyplot as plt
import numpy as np

import wecjax
from wecjax.config import GRAVITY, RHO_SEAWATER


def main():
    p = parser(__doc__)
    p.add_argument("--order", type=int, default=6)
    args = p.parse_args()
    out = outdir(args.out)
    hydro = wecjax.hemisphere(5.0, rho=RHO_SEAWATER, g=GRAVITY)
    fit = wecjax.fit_state_space(hydro, args.order)
    t = np.linspace(0.0, 15.0, 751)
    k = wecjax.retardation_kernel(hydro, t)
    k_fit = fit.ss.kernel(t)
    print(compare("K(0)", k[0], 1.1e5, "kg/s^2"))
    print(compare("min K(t)", k.min(), -4e4, "kg/s^2"))
    print(compare("time of min K(t)", t[np.argmin(k)], 2.0, "s"))
    print(f"max |K(t)| for t >= 10 s: {np.max(np.abs(k[t >= 10])):.3g} ({np.max(np.abs(k[t >= 10])) / k[0]:.2%} of K(0))")
    for n in (2, 4, 6, 8):
        print(f"order {n}: " + ", ".join(f"{key} {val:.3g}" for key, val in wecjax.fit_state_space(hydro, n).summary().items() if key != "order"))
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.plot(t, k, label="K(t) from B(omega) (Hulme 1982)")
    a.plot(t[::15], k_fit[::15], "o", mfc="none", label=f"state space, order {args.order}")
    a.set(xlabel="t [s]", ylabel="K(t) [kg/s^2]", title="Fig. 3: retardation kernel")
    a.legend()
    om = np.linspace(0.05, 5.0, 300)
    resp = fit.ss.frequency_response(om)
    b.plot(hydro.omega, hydro.damping, "k.", label="B, Hulme")
    b.plot(om, resp.real, label="B, state space")
    b.plot(hydro.omega, hydro.added_mass - hydro.added_mass_inf, "kx", label="A - A_inf, Hulme")
    b.plot(om, resp.imag / om, label="A - A_inf, state space")
    b.set(xlabel="omega [rad/s]", ylabel="[kg/s], [kg]")
    b.legend()
    fig.tight_layout()
    fig.savefig(out / "fig3_kernel.png", dpi=120)
    print(f"wrote {out / 'fig3_kernel.png'}")


if __name__ == "__main__":
    main()
