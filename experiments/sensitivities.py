"""Sensitivities of bore wear, ring wear and power to every design parameter at the reference.

For each parameter p of wecjax.design.DESIGN_BOUNDS: the gradient d f / d p and the elasticity
d log f / d log p of f = smooth peak of the soft bore-wear profile, ring wear rate, and mean
power. Reverse mode through the chunked diffrax solves, on a fixed ensemble (common random
numbers). Elasticities are computed from the gradient in the bounded design coordinates u via
d log p / d u (``Design.log_derivative``). The Jacobian is taken per
realization (vmap of jacrev), so each entry comes with a 95 % Student-t interval over the
realizations (the mean gradient's interval, divided by the ensemble-mean f). Prints the time
and peak memory of the Jacobian. Writes sensitivities.png. (Issue 4, item 5b.)

    python experiments/sensitivities.py --realizations 6 --duration 1500 --t-start 500   # ~20 min here
"""

import resource
import time

from _common import outdir, parser

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import wecjax
from wecjax import design as dz
from wecjax import montecarlo as mc


def main():
    p = parser(__doc__)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--t-start", type=float, default=100.0)
    args = p.parse_args()
    out = outdir(args.out)
    base = wecjax.reference_config()
    settings = mc.StreamSettings(duration=args.duration, t_start=args.t_start, soft_width=0.02)
    obj = dz.WearObjective(sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=mc.default_levels(base, 0.05), settings=settings)
    keys = jax.random.split(jax.random.PRNGKey(0), args.realizations)
    d0 = dz.Design.of(base)

    def quantities(d, key):
        _, aux = dz.evaluate(d, key[None], obj, base)
        return jnp.stack([aux["bore_wear_smooth_peak"], aux["ring_wear_rate"], aux["mean_power"], aux["failed"].astype(float)])

    f_all = np.asarray(eqx.filter_jit(jax.vmap(quantities, in_axes=(None, 0)))(d0, keys))  # [realization, 4]
    t0 = time.perf_counter()
    jac = eqx.filter_jit(jax.vmap(jax.jacrev(lambda d, k: quantities(d, k)[:3]), in_axes=(None, 0)))(d0, keys)
    jax.block_until_ready(jac)
    jac_s = time.perf_counter() - t0
    if f_all[:, 3].any():
        print(f"warning: {int(f_all[:, 3].sum())} realizations failed; their gradients are meaningless")
    f0 = f_all[:, :3].mean(axis=0)
    names = list(dz.DESIGN_BOUNDS)
    labels = ["bore wear (smooth peak)", "ring wear", "mean power"]
    phys = {k: float(v) for k, v in d0.physical().items()}
    print(f"reference, {args.realizations} realizations x {args.duration:g} s (statistics from {args.t_start:g} s), Hs = 4.25 m:")
    print(f"  bore wear smooth peak {f0[0]:.4g} m/s, ring wear {f0[1]:.4g} m/s, power {f0[2] / 1e3:.1f} kW")
    print(
        f"  per-realization Jacobian (3 outputs x 7 parameters, reverse mode): {jac_s:.0f} s including compilation, "
        f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB"
    )
    elasticity = np.zeros((3, len(names)))
    half = np.zeros((3, len(names)))
    log_derivative = d0.log_derivative()
    print(f"{'parameter':>18s} {'value':>10s} | " + " | ".join(f"{lab:>34s}" for lab in labels))
    for j, name in enumerate(names):
        unit = dz.DESIGN_BOUNDS[name][2]
        dlogp_du = float(log_derivative[name])
        du = np.asarray(jac.u[name])  # [realization, 3]
        mean, _, ci = mc.confidence_interval(du, axis=0)
        grad = mean / (dlogp_du * phys[name])  # d f / d p
        elasticity[:, j] = mean / (dlogp_du * f0)
        half[:, j] = ci / (dlogp_du * f0)
        cells = " | ".join(f"d/dp {grad[i]:+.3e}, e {elasticity[i, j]:+.3f} +- {half[i, j]:.3f}" for i in range(3))
        print(f"{name:>18s} {phys[name]:10.4g} | {cells}   [{unit}]")
    fig, ax = plt.subplots(figsize=(10, 4))
    x = np.arange(len(names))
    for i, lab in enumerate(labels):
        ax.bar(x + (i - 1) * 0.27, elasticity[i], width=0.27, yerr=half[i], capsize=2, label=lab)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(x, names, rotation=20)
    ax.set(ylabel="elasticity d log f / d log p", title=f"Sensitivities at the reference design ({args.realizations} x {args.duration:g} s; bars: 95 % CI)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "sensitivities.png", dpi=120)
    print(f"wrote {out / 'sensitivities.png'}")


if __name__ == "__main__":
    main()
