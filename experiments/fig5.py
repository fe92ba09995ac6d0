"""Fig. 5: fluid stiffness K_fluid(X) for L = 2.5 m, D = 0.16 m, alpha = 0.75, beta = 1.4e9 Pa.

Paper: ~2e7 N/m near mid-stroke, rising steeply toward both ends (faster toward the fully
retracted end), minimum at X_min (red dot). The values plotted in the paper (~2e7 at X = 0)
are those of beta = 1.4e9, the text's value; Table 1 needs 1.0e9 (see table1.py).
"""

from _common import compare, outdir, parser

import matplotlib.pyplot as plt
import numpy as np

import wecjax
from wecjax import pto


def main():
    args = parser(__doc__).parse_args()
    out = outdir(args.out)
    cyl = wecjax.Cylinder(half_length=2.5, volume=2 * np.pi * 0.08**2 * 2.5, area_ratio=0.75)
    beta = 1.4e9
    x = np.linspace(-2.45, 2.45, 981)
    k = np.asarray(pto.fluid_stiffness(x, cyl, beta))
    xmin = float(pto.minimum_stiffness_position(cyl))
    kmin = float(pto.fluid_stiffness(xmin, cyl, beta))
    print(compare("K_fluid(0)", float(pto.fluid_stiffness(0.0, cyl, beta)), 2e7, "N/m"))
    print(f"X_min = {xmin:.4f} m, K_min = {kmin:.4g} N/m (grid minimum at X = {x[np.argmin(k)]:.3f} m)")
    print(f"K_fluid(+2.4 m) = {float(pto.fluid_stiffness(2.4, cyl, beta)):.3g} N/m, K_fluid(-2.4 m) = {float(pto.fluid_stiffness(-2.4, cyl, beta)):.3g} N/m")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(x, k)
    ax.plot([xmin], [kmin], "ro", label=f"minimum, X = {xmin:.3f} m")
    ax.set(xlabel="piston position X [m]", ylabel="fluid stiffness [N/m]", ylim=(0, 2.5e8), title="Fig. 5: K_fluid(X), beta = 1.4e9 Pa")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "fig5_stiffness.png", dpi=120)
    print(f"wrote {out / 'fig5_stiffness.png'}")


if __name__ == "__main__":
    main()
