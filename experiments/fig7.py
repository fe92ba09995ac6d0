"""Fig. 7: buoy motion at Hs = 4.25 m, Tp = 9.5 s, L = 2.5 m, incompressible vs compressible.

Paper: X(t) within about +-2.5 m; the incompressible model has flat blocked periods, the
compressible one shows high-frequency oscillation (HFO) in them, at omega_n(X) >= omega_min
= 6.04 rad/s (Table 1). Prints max |X|, blocked fraction, and the HFO frequency measured in the
blocked periods against omega_n(X) of SPEC section 1 at the mean blocked position.
"""

from _common import compare, outdir, parser

import jax
import matplotlib.pyplot as plt
import numpy as np

import wecjax
from wecjax import blocked, pto


def main():
    p = parser(__doc__)
    p.add_argument("--t1", type=float, default=1250.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    out = outdir(args.out)
    params = wecjax.reference_config()
    sea = wecjax.SeaState(hs=4.25, tp=9.5)
    exc = wecjax.sea_excitation(jax.random.PRNGKey(args.seed), sea, params.body, args.t1)
    sols = {}
    for model in (wecjax.Incompressible(), wecjax.Compressible()):
        sol = wecjax.simulate(params, exc, t1=args.t1, model=model, save_dt=0.01).raise_for_status()
        sols[model.name] = (model, sol)
        print(f"{model.name:>14s}: {int(sol.num_steps)} steps ({int(sol.num_rejected_steps)} rejected)")
    ts = np.asarray(sols["compressible"][1].ts)
    win = ts >= args.t1 - 200.0
    fig, axes = plt.subplots(5, 1, figsize=(10, 12))
    for k, name in enumerate(("incompressible", "compressible")):
        model, sol = sols[name]
        x, v = np.asarray(sol.state("X")), np.asarray(sol.state("V"))
        axes[2 * k].plot(ts[win], x[win], lw=0.7)
        axes[2 * k].set_ylabel("X [m]")
        axes[2 * k + 1].plot(ts[win], v[win], lw=0.7)
        axes[2 * k + 1].set_ylabel("V [m/s]")
        axes[2 * k].set_title(f"{name} oil")
        print(compare(f"max |X| ({name}), last 200 s", float(np.max(np.abs(x[win]))), 2.5, "m"))
    # Blocked periods: where the incompressible model is stuck.
    model_i, sol_i = sols["incompressible"]
    obs_i = jax.vmap(lambda t, y: model_i.observables(t, y, params, exc))(sol_i.ts, sol_i.ys)
    stuck = np.asarray(obs_i["stuck"])
    print(f"blocked fraction (incompressible, t > 500 s): {stuck[ts > 500].mean():.3f}")
    xc, vc = np.asarray(sols["compressible"][1].state("X")), np.asarray(sols["compressible"][1].state("V"))
    zoom = (ts >= args.t1 - 55.0) & (ts <= args.t1 - 30.0)
    axes[4].plot(ts[zoom], xc[zoom], lw=0.8, label="compressible")
    axes[4].plot(ts[zoom], np.asarray(sol_i.state("X"))[zoom], lw=0.8, label="incompressible")
    axes[4].set_ylabel("X [m]")
    axes[4].set_xlabel("t [s]")
    axes[4].legend()
    fig.tight_layout()
    fig.savefig(out / "fig7_motion.png", dpi=120)
    # HFO frequency: velocity zero crossings inside long blocked periods of the compressible run.
    edges = np.flatnonzero(np.diff(stuck.astype(int)))
    freqs, omega_n, amplitudes = [], [], []
    cyl, body, beta = params.cylinder, params.body, params.oil.bulk_modulus
    for a, b in zip(edges[:-1], edges[1:]):
        if not stuck[a + 1] or ts[a] < 500 or ts[b] - ts[a] < 3.0:
            continue
        seg = slice(a + 1 + 50, b)  # skip 0.5 s after the valves close
        vv = vc[seg]
        crossings = np.flatnonzero(np.sign(vv[1:]) != np.sign(vv[:-1]))
        if crossings.size < 4:
            continue
        half_periods = np.diff(ts[seg][crossings])
        freqs.append(np.pi / np.median(half_periods))
        xs = xc[seg] - np.polyval(np.polyfit(ts[seg], xc[seg], 2), ts[seg])  # remove the slow drift
        amplitudes.append(0.5 * (xs.max() - xs.min()))
        omega_n.append(float(pto.natural_frequency(np.mean(xc[seg]), cyl, beta, body.mass + body.added_mass_inf, body.hydrostatic_stiffness)))
    if freqs:
        freqs, omega_n = np.array(freqs), np.array(omega_n)
        print(
            f"HFO in {freqs.size} blocked periods: measured {np.median(freqs):.2f} rad/s (median), "
            f"omega_n(X) {np.median(omega_n):.2f} rad/s, ratio {np.median(freqs / omega_n):.3f}"
        )
        print(
            f"HFO amplitude in X (half peak-to-peak after removing the drift): median {1e3 * np.median(amplitudes):.1f} mm, "
            f"largest {1e3 * np.max(amplitudes):.1f} mm (paper Fig. 7e: a few cm)"
        )
        beta = float(params.oil.bulk_modulus)
        wmin = float(pto.natural_frequency(pto.minimum_stiffness_position(cyl), cyl, beta, body.mass + body.added_mass_inf, body.hydrostatic_stiffness))
        print(
            f"lowest omega_n(X) over those periods {np.min(omega_n):.2f} rad/s >= omega_min {wmin:.2f} rad/s "
            f"(beta = {beta:.2g} Pa; Table 1's 6.04 rad/s is for beta = 1.0e9)"
        )
    # Every blocked period of the compressible record (all valves shut), as wecjax.blocked sees it.
    model_c, sol_c = sols["compressible"]
    obs_c = jax.vmap(lambda t, y: model_c.observables(t, y, params, exc))(sol_c.ts, sol_c.ys)
    late = ts >= 500.0
    rows = blocked.periods(ts[late], xc[late], vc[late], {k: np.asarray(a)[late] for k, a in obs_c.items()}, params)
    print(f"{len(rows)} blocked periods (valves all shut) after 500 s; the first 12:")
    print("  start [s]  duration [s]  X [m]  decel [m/s^2]  a/omega^2 [mm]  amplitude [mm]  D/2 [mm]  cycles  ended by")
    for r in rows[:12]:
        print(
            f"  {r['start']:9.2f}  {r['duration']:12.2f}  {r['position']:5.2f}  {r['entry_deceleration']:13.2f}  "
            f"{1e3 * r['entry_amplitude']:14.1f}  {1e3 * r['amplitude']:14.1f}  {0.5e3 * r['dead_band']:8.1f}  {r['cycles']:6.1f}  "
            f"{'+'.join(r['ended_by']) or 'record end'}"
        )
    clipped = np.mean([2 * r["entry_amplitude"] > r["dead_band"] for r in rows])
    print(f"clipping number 2 A / D > 1 in {clipped:.0%} of them (the first swing reaches the far side of the dead band; docs/hfo.md)")
    print(f"wrote {out / 'fig7_motion.png'}")


if __name__ == "__main__":
    main()
