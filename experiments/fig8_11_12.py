"""Figs. 8, 11, 12: power spectra of the high-pass filtered motion for L = 2.5, 1.5, 4.0 m.

Paper (Hs = 4.25 m, Tp = 9.5 s): the HFO power lies above omega_min of Table 1 (red dots), at
higher frequency for shorter cylinders; peak densities ~0.4, 3.5 and 25 mm^2 s for L = 1.5,
2.5, 4.0 m. Above 3 rad/s the whole record's spectrum is dominated by the harmonics of the
clipped wave-frequency motion (corners at the blocked periods) and falls monotonically; the
spectrum of the blocked periods alone (wecjax.blocked: V gated to them, over omega^2) shows the
HFO as a hump, whose peak this prints against omega_n at mid-stroke. ``--generator-damping``
runs another machine (e.g. 160, the heavy-PTO side of docs/hfo.md's map, with the HP pressure
started near its operating point). The cylinders are run "with the same pressure input"
(the paper's wording): wecjax.config.cylinder_variant(L, keep="pressure"). Our omega_min uses
beta = 1.4e9 Pa; the paper's dots are Table 1's (beta = 1.0e9), printed beside.
"""

from _common import outdir, parser
from _study import ensemble

import matplotlib.pyplot as plt
import numpy as np

from wecjax import pto
from wecjax.config import cylinder_variant

TABLE1_OMEGA_MIN = {1.5: 9.90, 2.5: 6.04, 4.0: 3.93}
PAPER_PEAK = {1.5: 0.4, 2.5: 3.5, 4.0: 25.0}  # top of the y axes of Figs. 11, 8, 12 [mm^2 s]


def main():
    p = parser(__doc__)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--generator-damping", type=float, default=None, help="R_g [N m s/rad] at L = 2.5 m (default: the reference's)")
    p.add_argument("--hp-pressure", type=float, default=None, help="initial HP pressure [Pa] with --generator-damping")
    p.add_argument("--preset", help="a named machine (wecjax.presets, e.g. paper) at L = 2.5 m, its R_g scaled as above")
    args = p.parse_args()
    out = outdir(args.out)
    fig, axes = plt.subplots(3, 1, figsize=(8, 9))
    peaks = {}
    for ax, length in zip(axes, (2.5, 1.5, 4.0)):
        overrides = {}
        if args.generator_damping is not None:
            overrides = {"motor.generator_damping": args.generator_damping * length / 2.5}  # keep="pressure": R_g by A_p,ref / A_p
            if args.hp_pressure is not None:
                overrides.update({"hp.initial_pressure": args.hp_pressure, "hp.precharge_pressure": args.hp_pressure / 3})
        if args.preset is not None:
            from wecjax.presets import preset

            overrides = dict(preset(args.preset))
            overrides["motor.generator_damping"] *= length / 2.5
        params = cylinder_variant(length, keep="pressure", overrides=overrides)
        r = ensemble(params, 4.25, realizations=args.realizations, duration=args.duration, t_start=args.duration / 3, fused=True)
        omega = np.asarray(r["psd_omega"])
        body = params.body
        wmin = float(
            pto.natural_frequency(
                pto.minimum_stiffness_position(params.cylinder),
                params.cylinder,
                params.oil.bulk_modulus,
                body.mass + body.added_mass_inf,
                body.hydrostatic_stiffness,
            )
        )
        hp = np.where(omega >= 3.0, r["psd"], 0.0)
        band = (omega >= 3.0) & (omega <= 30)
        near = np.abs(omega - wmin) <= 0.5
        above = omega >= wmin
        at_min, max_above = 1e6 * hp[near].mean(), 1e6 * hp[above].max()
        frac = hp[above].sum() / hp.sum()
        peaks[length] = at_min
        print(
            f"L = {length} m: omega_min ours {wmin:.2f} rad/s (Table 1: {TABLE1_OMEGA_MIN[length]:.2f}); PSD at omega_min {at_min:.3g} mm^2 s, "
            f"largest above it {max_above:.3g} mm^2 s (paper's peak ~{PAPER_PEAK[length]} mm^2 s); {frac:.1%} of the power above 3 rad/s "
            f"lies above omega_min ({r['n_realizations']} realizations, {r['n_failed']} failed)"
        )
        blocked = np.asarray(r["psd_blocked"])
        peak = float(omega[band][np.argmax(blocked[band])])
        w0 = float(pto.natural_frequency(0.0, params.cylinder, params.oil.bulk_modulus, body.mass + body.added_mass_inf, body.hydrostatic_stiffness))
        print(
            f"  blocked periods only: peak at {peak:.2f} rad/s, omega_n(0) {w0:.2f} rad/s, omega_min {wmin:.2f} rad/s; "
            f"peak density {1e6 * blocked[band].max():.3g} mm^2 s/rad; blocked {r['blocked_fraction']:.2f} of the time"
        )
        ax.semilogy(omega[band], 1e6 * hp[band], label=f"L = {length} m, whole record high-passed at 3 rad/s")
        ax.semilogy(omega[band], 1e6 * blocked[band], label="blocked periods only")
        ax.semilogy([wmin], [at_min], "ro", label=f"omega_min = {wmin:.2f} rad/s")
        ax.set(ylabel="PSD [mm^2 s]")
        ax.legend()
    axes[-1].set_xlabel("omega [rad/s]")
    fig.tight_layout()
    name = "fig8_11_12_hfo_spectra" + (f"_{args.preset}" if args.preset else "") + ".png"
    fig.savefig(out / name, dpi=120)
    order = peaks[1.5] < peaks[2.5] < peaks[4.0]
    print(f"HFO power density at omega_min grows with L as the paper's peaks do (0.4, 3.5, 25 mm^2 s for L = 1.5, 2.5, 4.0): {'yes' if order else 'no'}")
    print(f"wrote {out / name}")


if __name__ == "__main__":
    main()
