"""Reproducer: the bulk-modulus gradient of tests/test_simulate.py's objective against tolerance.

The objective (4 s from rest, reference machine, mean X^2 + 1e-14 mean P_A^2) is differentiated
with respect to ``oil.bulk_modulus`` by reverse mode through diffrax (what the test checks), by
reverse mode with every step checkpointed (``RecursiveCheckpointAdjoint(checkpoints=max_steps)``),
by forward mode through diffrax (``adjoint=diffrax.ForwardMode()``), and by central differences
with a 1e-3 relative step, at each tolerance given. Measured 2026-12-13 (issue 5's closing
note), with ``python experiments/gradient_bulk_modulus.py 1e-7 1e-9``:

    tol 1e-07: reverse -2.91936e-11, every step checkpointed -2.89492e-11, forward -2.89492e-11, central -2.90262e-11
    tol 1e-09: reverse -7.58081e-11, every step checkpointed -2.90204e-11, forward -2.90204e-11, central -2.90306e-11

Reverse mode with diffrax's default checkpointing is wrong, and more so at tight tolerance; with
every step checkpointed (nothing recomputed in the backward pass) it equals forward mode to
every digit printed, and both converge to the central difference. So the fault is in the
recomputation: the likely cause is that the backward pass's re-run of a forward segment, a
differently compiled program, rounds differently, and on this stiff, kinked system the adaptive
steps then differ from the ones the forward pass took, so the backward pass differentiates
another step sequence than the one that produced the output.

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
        # Every step checkpointed (max_steps of them), so the backward pass recomputes nothing.
        rev_all = float(jax.grad(objective)(beta, params, exc, t1, tol, diffrax.RecursiveCheckpointAdjoint(checkpoints=200_000)))
        fwd = float(jax.jacfwd(objective)(beta, params, exc, t1, tol, diffrax.ForwardMode()))
        h = 1e-3 * float(beta)
        fd = (float(objective(beta + h, params, exc, t1, tol, None)) - float(objective(beta - h, params, exc, t1, tol, None))) / (2 * h)
        print(f"tol {tol:g}: reverse {rev:.5e}, reverse with every step checkpointed {rev_all:.5e}, forward {fwd:.5e}, "
              f"central differences (1e-3) {fd:.5e}", flush=True)


if __name__ == "__main__":
    main()
