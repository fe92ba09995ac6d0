"""Is there a cylinder size with minimum bore wear? A sweep, and gradient descent checked against it.

The paper's claim (Section 4, Fig. 17): the crossing rate falls with L while the sealed
pressure rises with L (at fixed machinery force), so the bore wear k P kappa t_R has a minimum.
The cylinder family is wecjax.config.resize_cylinder(keep="force"): a new (L, V) with the
generator resistance, HP pre-charge and pressure scaled to keep the machinery force.

``--mode sweep``: L (at the reference V) on a grid; Monte Carlo bore-wear peak, ring wear and
power with 95 % intervals, hard counts, the same keys for every L.

``--mode descent`` (issue 4, item 5a): for one size variable (``--param half_length`` or
``volume``), minimise the power-constrained soft objective of wecjax.design (smooth peak of the
bore-wear profile, normalised by the reference design, plus the penalty when the mean power
falls below ``--power-fraction`` of the reference power; no ring term) by Adam on the bounded
design coordinate, from the reference. The same objective, on the same realizations, is then
evaluated on a grid of the variable, and the descent's answer is checked against the grid's
minimum and against where the grid's mean power crosses the target (with the wear monotone
in the variable, the constrained optimum sits there). ``--centre X --grid A B`` skips the
descent for a finer grid. Writes optimum_<param>.png.
"""

from _common import outdir, parser
from _study import ensemble

import equinox as eqx
import jax
import matplotlib.pyplot as plt
import numpy as np

import wecjax
from wecjax import design as dz
from wecjax import montecarlo as mc
from wecjax.config import REFERENCE_VOLUME, cylinder_variant, reference_config


def sweep(args, out):
    ap_ref = float(reference_config().cylinder.piston_area)
    rows = []
    for length in args.lengths:
        ratio = 2.0 * length * ap_ref / REFERENCE_VOLUME
        params = cylinder_variant(length, keep="force")
        r = ensemble(params, args.hs, realizations=args.realizations, duration=args.duration, t_start=args.duration / 3)
        k = int(np.argmax(r["bore_wear_rate"]))
        rows.append((length, r["bore_wear_rate"][k], r["bore_wear_rate_ci"][k], r["ring_wear_rate"], r["ring_wear_rate_ci"], r["mean_power"]))
        print(
            f"L = {length:.2f} m (A_p x {1 / ratio:.2f}): bore wear peak {r['bore_wear_rate'][k]:.4g} +- {r['bore_wear_rate_ci'][k]:.2g} m/s "
            f"at X = {r['levels'][k]:+.2f} m, ring {r['ring_wear_rate']:.4g} m/s, power {r['mean_power'] / 1e3:.1f} kW, "
            f"velocity reversals {r['velocity_zero_crossing_rate']:.2f} 1/s, mean pressure {r['mean_cylinder_pressure'] / 1e6:.1f} MPa"
            + (f", {r['n_failed']} failed" if r["n_failed"] else ""),
            flush=True,
        )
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


def descent(args, out):
    base = reference_config()
    name = f"cylinder.{args.param}"  # a design parameter by its dotted path
    sea = wecjax.SeaState(args.hs, 9.5)
    settings = mc.StreamSettings(duration=args.duration, t_start=args.t_start, chunk=50.0, soft_width=0.02)
    levels = mc.default_levels(base, 0.05)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.realizations)
    start = dz.Design.of(base, [name], keep="force")
    probe = dz.WearObjective(sea_states=(sea,), weights=(1.0,), levels=levels, settings=settings)
    _, ref = eqx.filter_jit(lambda d: dz.evaluate(d, keys, probe, base))(start)
    p_ref = float(ref["mean_power"])
    obj = dz.WearObjective(
        sea_states=(sea,),
        weights=(1.0,),
        levels=levels,
        settings=settings,
        penalty=dz.Penalty(ring_weight=0.0, power_target=args.power_fraction * p_ref, power_scale=0.02 * p_ref, bore_ref=float(ref["bore_wear_peak"])),
    )
    print(
        f"{name}: reference {float(start.physical()[name]):.4g}; {args.realizations} realizations x {args.duration:g} s "
        f"(statistics from {args.t_start:g} s), Hs = {args.hs} m; power target {obj.penalty.power_target / 1e3:.1f} kW "
        f"({args.power_fraction:.0%} of the reference {p_ref / 1e3:.1f} kW)",
        flush=True,
    )

    def progress(r):
        print(
            f"  descent {r['iteration']:3d}: {name} = {r['design'][name]:.4f}, J = {r['objective']:.4f}, "
            f"soft bore peak {r['bore_wear_peak']:.4g} m/s, power {r['mean_power'] / 1e3:.1f} kW" + (f", {r['failed']} failed" if r["failed"] else ""),
            flush=True,
        )

    if args.centre is None:
        best, history = dz.optimise(base, obj, keys, iterations=args.iterations, learning_rate=args.learning_rate, start=start, progress=progress)
        x_gd = float(best.physical()[name])
    else:  # grid only, around a given value (e.g. a finer look at an earlier descent's answer)
        history, x_gd = [], float(args.centre)

    lo, hi = dz.DESIGN_BOUNDS[name][:2]
    grid = np.linspace(*(args.grid if args.grid else (max(lo * 1.02, 0.85 * x_gd), min(hi * 0.98, 1.15 * x_gd))), args.grid_points)
    f = eqx.filter_jit(lambda d: dz.evaluate(d, keys, obj, base))
    values = []
    for x in grid:
        j, aux = f(dz.Design.from_physical({name: x}, keep="force"))
        values.append((float(j), float(aux["bore_wear_peak"]), float(aux["mean_power"])))
        print(
            f"  grid {name} = {x:.4f}: J = {values[-1][0]:.4f}, soft bore peak {values[-1][1]:.4g} m/s, power {values[-1][2] / 1e3:.1f} kW"
            + (f", {int(aux['failed'])} failed" if int(aux["failed"]) else ""),
            flush=True,
        )
    jv = np.array([v[0] for v in values])
    pw = np.array([v[2] for v in values])
    k = int(np.argmin(jv))
    spacing = float(grid[1] - grid[0])
    where = "interior" if 0 < k < len(grid) - 1 else "at the end of the grid"
    print(
        f"{name}: {'gradient descent' if history else 'centre'} {x_gd:.4f}; lowest J on the grid at {grid[k]:.4f} ({where}; "
        f"grid spacing {spacing:.3g}); difference {x_gd - grid[k]:+.4f} = {(x_gd - grid[k]) / spacing:+.2f} grid spacings"
    )
    # Where the power constraint binds (linear interpolation of the grid's power): with the
    # wear monotone in the variable, the constrained optimum sits there.
    cross = [
        float(grid[i] + (obj.penalty.power_target - pw[i]) * (grid[i + 1] - grid[i]) / (pw[i + 1] - pw[i]))
        for i in range(len(grid) - 1)
        if (pw[i] - obj.penalty.power_target) * (pw[i + 1] - obj.penalty.power_target) < 0
    ]
    if cross:
        print(f"{name}: mean power crosses the target at {', '.join(f'{c:.4f}' for c in cross)} (grid interpolation)")
    if history:
        j_best = min(h["objective"] for h in history if h["failed"] == 0 and h["feasible"])
        print(f"J: reference {history[0]['objective']:.4f}, descent (best feasible) {j_best:.4f}, grid minimum {jv[k]:.4f}")

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(grid, jv, "o-", label="objective on the grid")
    xs = [h["design"][name] for h in history]
    ax[0].plot(xs, [h["objective"] for h in history], "x--", color="C3", label="gradient-descent iterates")
    ax[0].axvline(grid[k], color="C0", lw=0.8, ls=":")
    ax[0].set(
        xlabel=f"{name} [{dz.DESIGN_BOUNDS[name][2]}] (constant machinery force)", ylabel="J", yscale="log", title="power-constrained bore-wear objective"
    )
    ax[0].legend()
    ax[1].plot(grid, [v[1] for v in values], "o-", color="C1")
    ax[1].set(xlabel=name, ylabel="soft bore-wear peak [m/s]")
    ax2 = ax[1].twinx()
    ax2.plot(grid, [v[2] / 1e3 for v in values], "s-", color="C2")
    ax2.axhline(obj.penalty.power_target / 1e3, color="C2", ls=":")
    ax2.set_ylabel("mean power [kW] (dotted: target)")
    fig.tight_layout()
    fig.savefig(out / f"optimum_{name}.png", dpi=120)
    print(f"wrote {out / f'optimum_{name}.png'}")


def main():
    p = parser(__doc__)
    p.add_argument("--mode", choices=("sweep", "descent"), default="descent")
    p.add_argument("--hs", type=float, default=4.25)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=None, help="default 1500 s (sweep), 500 s (descent)")
    p.add_argument("--t-start", type=float, default=100.0, help="descent: statistics from this time [s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lengths", type=float, nargs="+", default=[1.5, 2.0, 2.5, 3.0, 3.5], help="sweep: L values [m]")
    p.add_argument("--param", choices=("half_length", "volume"), default="half_length", help="descent: the size variable")
    p.add_argument("--power-fraction", type=float, default=0.95)
    p.add_argument("--iterations", type=int, default=12)
    p.add_argument("--learning-rate", type=float, default=0.15)
    p.add_argument("--grid", type=float, nargs=2, default=None, help="descent: grid range (default 0.85-1.15 x the descent's answer)")
    p.add_argument("--grid-points", type=int, default=9)
    p.add_argument("--centre", type=float, default=None, help="descent mode without the descent: only the grid, around this value")
    args = p.parse_args()
    out = outdir(args.out)
    if args.duration is None:
        args.duration = 1500.0 if args.mode == "sweep" else 500.0
    (sweep if args.mode == "sweep" else descent)(args, out)


if __name__ == "__main__":
    main()
