"""Table 1: minimum fluid stiffness K_min, its position X_min and omega_min per cylinder length.

Prints ours beside the paper's printed values, for the bulk modulus that reproduces them
(1.0e9 Pa) and for the text's 1.4e9 Pa, and writes table1.png (K_min and omega_min against L).
"""

from _common import outdir, parser

import matplotlib.pyplot as plt

import wecjax
from wecjax.cli import TABLE1_LENGTHS
from wecjax.config import PAPER, PAPER_TABLE1
from wecjax.pto import stiffness_table

PRINTED = PAPER_TABLE1  # L: (D, X_min, K_min [1e7 N/m], omega_min)


def main():
    args = parser(__doc__).parse_args()
    out = outdir(args.out)
    p = wecjax.reference_config()
    mass, stiff = float(p.body.mass + p.body.added_mass_inf), float(p.body.hydrostatic_stiffness)
    volume, alpha = float(p.cylinder.volume), float(p.cylinder.area_ratio)
    tables = {beta: stiffness_table(TABLE1_LENGTHS, volume, alpha, beta, mass, stiff) for beta in (PAPER["table1_bulk_modulus"], PAPER["bulk_modulus"])}
    beta = PAPER["table1_bulk_modulus"]
    print(f"V = {volume:.7g} m^3 (D = 0.16 m at L = 2.5 m), alpha = {alpha}, m + A_inf = {mass:.4g} kg, S = {stiff:.5g} N/m, beta = {beta:.2g} Pa")
    print(f"{'L':>4s} | {'D ours/paper':>15s} | {'X_min ours/paper':>17s} | {'K_min [1e7] ours/paper':>23s} | {'omega_min ours/paper':>20s} | digits")
    mismatches = 0
    for row in tables[beta]:
        d, x, k, w = PRINTED[row["L"]]
        ours = (round(row["D"], 4), round(row["X_min"], 4), round(row["K_min"] / 1e7, 4), round(row["omega_min"], 2))
        ok = ours == (d, x, k, w)
        mismatches += not ok
        print(
            f"{row['L']:4.1f} | {ours[0]:.4f} / {d:.4f} | {ours[1]:+.4f} / {x:+.4f} | {ours[2]:10.4f} / {k:10.4f} | {ours[3]:8.2f} / {w:8.2f} | {'all equal' if ok else 'DIFFER'}"
        )
    print(f"rows differing from the printed digits: {mismatches} of {len(PRINTED)}")
    print(
        f"with the text's beta = {PAPER['bulk_modulus']:.2g} Pa: K_min(L = 2.5) = {tables[PAPER['bulk_modulus']][3]['K_min']:.4g} N/m "
        f"(paper 1.4002e7), omega_min = {tables[PAPER['bulk_modulus']][3]['omega_min']:.3f} rad/s (paper 6.04)"
    )
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for bb, rows in tables.items():
        a.plot([r["L"] for r in rows], [r["K_min"] for r in rows], "o-", label=f"ours, beta = {bb:.2g} Pa")
        b.plot([r["L"] for r in rows], [r["omega_min"] for r in rows], "o-", label=f"ours, beta = {bb:.2g} Pa")
    a.plot(list(PRINTED), [v[2] * 1e7 for v in PRINTED.values()], "kx", ms=9, label="paper, Table 1")
    b.plot(list(PRINTED), [v[3] for v in PRINTED.values()], "kx", ms=9, label="paper, Table 1")
    a.set(xlabel="L [m]", ylabel="K_min [N/m]", yscale="log")
    b.set(xlabel="L [m]", ylabel="omega_min [rad/s]")
    a.legend()
    b.legend()
    fig.tight_layout()
    fig.savefig(out / "table1.png", dpi=120)
    print(f"wrote {out / 'table1.png'}")


if __name__ == "__main__":
    main()
