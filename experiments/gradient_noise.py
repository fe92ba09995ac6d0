"""How noisy is the gradient of one realization, and what do the ensemble and the smoothing do?

(Issue 4, item 6.) Three measurements at the reference design, Hs = 4.25 m:

1. **Nonsmoothness.** One realization, the bore-wear peak as a function of R_g on a fine grid
   (+-1 %): with hard level counts it is piecewise constant with jumps (its derivative is zero
   or undefined, so finite differences are meaningless at small steps); with soft counts of
   width w it is smooth, and its finite-difference slope is compared with the AD gradient.
2. **Realization-to-realization spread.** Per-realization gradients (vmap of grad) of the
   smooth bore-wear peak with respect to every design parameter, as elasticities
   d log f / d log p relative to the ensemble mean, for records of several lengths: mean,
   standard deviation across realizations, the standard error of the ensemble mean, and the
   number of realizations that would bring the standard error to 10 % of the mean.
3. **Smoothing width.** The same at one record length for several soft widths w: the spread
   and the bias (the ensemble-mean gradient moves with w).

Writes gradient_noise.png. Takes about 15 min on 2 cores with the defaults.
"""

from _common import outdir, parser

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import wecjax
from wecjax import design as dz
from wecjax import montecarlo as mc
from wecjax import wear


def smooth_peak_fn(obj, base):
    def f(d, key):
        return dz.evaluate(d, key[None], obj, base)[1]["bore_wear_smooth_peak"]

    return f


def make_obj(base, duration, t_start, width):
    settings = mc.StreamSettings(duration=duration, t_start=t_start, chunk=50.0, soft_width=width)
    return dz.WearObjective(
        sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=mc.default_levels(base, 0.05), settings=settings, penalty=dz.Penalty(bore_ref=1.2e-14)
    )


def scan_rg(base, key, duration, t_start, widths, rel=0.01, points=41):
    """Bore-wear peak of one realization against R_g: hard counts and soft counts per width."""
    sea = wecjax.SeaState(4.25, 9.5)
    levels = jnp.asarray(mc.default_levels(base, 0.05))
    rgs = float(base.motor.generator_damping) * (1 + np.linspace(-rel, rel, points))
    rows = {}
    for w in widths:
        st = mc.StreamSettings(duration=duration, t_start=t_start, chunk=50.0, soft_width=w)

        @eqx.filter_jit
        def stats(rg):
            p = eqx.tree_at(lambda q: q.motor.generator_damping, base, rg)
            s = mc.wear_statistics(p, wecjax.realize(key, sea), levels, settings=st)
            hard = wear.bore_wear_rate(s.pressure_at_crossings, s.time)
            soft = wear.bore_wear_rate(s.soft_pressure_at_crossings, s.time)
            return jnp.max(hard), jnp.max(soft), s.result

        out = [stats(jnp.asarray(rg)) for rg in rgs]
        rows[w] = (np.array([float(o[0]) for o in out]), np.array([float(o[1]) for o in out]), [int(o[2]) for o in out])
        # The AD slope of the soft peak (a plain max: the argmax level is fixed locally).
        g = float(eqx.filter_jit(jax.grad(lambda rg: stats(rg)[1]))(jnp.asarray(float(base.motor.generator_damping))))
        rows[w] = rows[w] + (g,)
    return rgs, rows


def main():
    p = parser(__doc__)
    p.add_argument("--realizations", type=int, default=8)
    p.add_argument("--durations", type=float, nargs="+", default=[150.0, 400.0, 1000.0])
    p.add_argument("--widths", type=float, nargs="+", default=[0.005, 0.02, 0.08])
    p.add_argument("--width-duration", type=float, default=400.0)
    p.add_argument("--scan-duration", type=float, default=300.0)
    args = p.parse_args()
    out = outdir(args.out)
    base = wecjax.reference_config()
    d0 = dz.Design.of(base)
    names = list(d0.u)
    scale = {n: float(v) for n, v in d0.log_derivative().items()}
    keys = jax.random.split(jax.random.PRNGKey(7), args.realizations)

    # 1. Nonsmoothness of a single realization.
    rgs, scan = scan_rg(base, keys[0], args.scan_duration, 50.0, args.widths)
    print(f"1. one realization x {args.scan_duration:g} s, bore-wear peak against R_g (+-1 %, 41 points):")
    for w, (hard, soft, res, g) in scan.items():
        jumps = int(np.sum(np.abs(np.diff(hard)) > 0))
        fd_small = (soft[21] - soft[19]) / (rgs[21] - rgs[19])
        fd_wide = (soft[-1] - soft[0]) / (rgs[-1] - rgs[0])
        hard_fd_small = (hard[21] - hard[19]) / (rgs[21] - rgs[19])
        hard_fd_wide = (hard[-1] - hard[0]) / (rgs[-1] - rgs[0])
        print(
            f"   w = {w:g} m: hard peak changes at {jumps} of 40 steps (total variation "
            f"{np.sum(np.abs(np.diff(hard))):.3g} against net change {abs(hard[-1] - hard[0]):.3g} m/s); hard FD slope "
            f"{hard_fd_small:+.3e} (h = 0.05 %) / {hard_fd_wide:+.3e} (h = 1 %); soft: AD {g:+.3e}, FD {fd_small:+.3e} (h = 0.05 %), "
            f"{fd_wide:+.3e} (h = 1 %) [m/s per N m s/rad]" + (f"; failures {sum(r != 0 for r in res)}" if any(res) else ""),
            flush=True,
        )

    # 2. and 3. Per-realization gradients.
    def spread(duration, width):
        obj = make_obj(base, duration, min(100.0, duration / 3), width)
        f = smooth_peak_fn(obj, base)
        vals = eqx.filter_jit(jax.vmap(f, in_axes=(None, 0)))(d0, keys)
        grads = eqx.filter_jit(jax.vmap(eqx.filter_grad(f), in_axes=(None, 0)))(d0, keys)
        fm = float(jnp.mean(vals))
        e = np.stack([np.asarray(grads.u[n]) / (scale[n] * fm) for n in names])  # [param, realization]
        return fm, e

    rows = []
    configs = [(t, 0.02) for t in args.durations] + [(args.width_duration, w) for w in args.widths if w != 0.02]
    for duration, width in configs:
        fm, e = spread(duration, width)
        mean, sd = e.mean(axis=1), e.std(axis=1, ddof=1)
        se = sd / np.sqrt(e.shape[1])
        need = np.ceil((sd / (0.1 * np.maximum(np.abs(mean), 1e-12))) ** 2)
        rows.append((duration, width, mean, sd, se, need))
        print(f"2/3. {args.realizations} realizations x {duration:g} s, w = {width:g} m (bore peak {fm:.4g} m/s): elasticity of the bore-wear peak")
        for i, n in enumerate(names):
            print(
                f"     {n:>18s}: mean {mean[i]:+.3f}, sd per realization {sd[i]:.3f} (CV {sd[i] / max(abs(mean[i]), 1e-12):.2f}), "
                f"SE of the mean {se[i]:.3f}; realizations for SE = 10 %: {need[i]:.0f}",
                flush=True,
            )

    fig, ax = plt.subplots(1, 2, figsize=(12, 4))
    for w, (hard, soft, _, _) in scan.items():
        ax[0].plot(rgs, soft, label=f"soft, w = {w:g} m")
    ax[0].plot(rgs, scan[args.widths[0]][0], "k.-", lw=0.8, label="hard counts")
    ax[0].set(xlabel="R_g [N m s/rad]", ylabel="bore-wear peak [m/s]", title="one realization")
    ax[0].legend(fontsize=8)
    x = np.arange(len(names))
    for k, (duration, width, mean, sd, se, _) in enumerate(rows):
        ax[1].errorbar(x + 0.1 * (k - len(rows) / 2), mean, yerr=sd, fmt="o", capsize=2, label=f"T = {duration:g} s, w = {width:g} m (bar: sd per realization)")
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_xticks(x, names, rotation=20)
    ax[1].set(ylabel="elasticity of the bore-wear peak")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "gradient_noise.png", dpi=120)
    print(f"wrote {out / 'gradient_noise.png'}")


if __name__ == "__main__":
    main()
