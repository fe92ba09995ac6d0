"""Reproducer: the bulk-modulus gradient of tests/test_simulate.py's objective against tolerance.

The objective (4 s from rest, reference machine, mean X^2 + 1e-14 mean P_A^2) is differentiated
with respect to ``oil.bulk_modulus`` by reverse mode through diffrax (what the test checks), by
forward mode through diffrax (``adjoint=diffrax.ForwardMode()``), and by central differences
with a 1e-3 relative step, at each tolerance given. Measured 2026-12-13 (issue 5's closing
note), with ``python experiments/gradient_bulk_modulus.py 1e-7 1e-9``:

    tol 1e-07: reverse -2.91936e-11, forward -2.89492e-11, central differences (1e-3) -2.90262e-11
    tol 1e-09: reverse -7.58081e-11, forward -2.90204e-11, central differences (1e-3) -2.90306e-11

Forward mode through diffrax converges to the central difference as the tolerance tightens;
reverse mode (``RecursiveCheckpointAdjoint``, the default of ``wecjax.simulate``) does not. The
two differentiate the same discrete solve, so the reverse pass is at fault somewhere (not yet
found: the stages' implicit-function derivative, the end-stop event, the checkpointing).

    python experiments/gradient_bulk_modulus.py 1e-7 1e-9
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import wecjax  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from helpers import sea  # noqa: E402  (the test's excitation)


def objective(beta, params, exc, t1, tol, adjoint):
    p = eqx.tree_at(lambda p: p.oil.bulk_modulus, params, beta)
    sol = wecjax.simulate(p, exc, t1=t1, save_dt=0.25, rtol=tol, atol=tol, max_steps=200_000, adjoint=adjoint)
    return jnp.mean(sol.state("X") ** 2) + 1e-14 * jnp.mean(sol.state("P_A") ** 2)


def main():
    params, t1 = wecjax.reference_config(), 4.0
    exc = sea(params, t1=t1)
    beta = jnp.asarray(params.oil.bulk_modulus)
    for tol in [float(a) for a in sys.argv[1:]] or [1e-7, 1e-9]:
        rev = float(jax.grad(objective)(beta, params, exc, t1, tol, diffrax.RecursiveCheckpointAdjoint()))
        fwd = float(jax.jacfwd(objective)(beta, params, exc, t1, tol, diffrax.ForwardMode()))
        h = 1e-3 * float(beta)
        fd = (float(objective(beta + h, params, exc, t1, tol, None)) - float(objective(beta - h, params, exc, t1, tol, None))) / (2 * h)
        print(f"tol {tol:g}: reverse {rev:.5e}, forward {fwd:.5e}, central differences (1e-3) {fd:.5e}", flush=True)


if __name__ == "__main__":
    main()
