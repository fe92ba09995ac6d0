"""Reproducer: the bulk-modulus gradient of tests/test_simulate.py's objective, by AD mode and tolerance.

The objective (4 s from rest, reference machine, mean X^2 + 1e-14 mean P_A^2) is differentiated
with respect to ``oil.bulk_modulus``:

* by reverse mode with ``wecjax.ReplayAdjoint`` (``simulate``'s default since 2026-12-13: the
  backward pass replays the forward pass's accepted steps), with diffrax's default number of
  checkpoints and with 16;
* by reverse mode with diffrax's ``RecursiveCheckpointAdjoint`` (the default before), with its
  default number of checkpoints, 16, 1024 and every step (``max_steps``) checkpointed;
* by forward mode through diffrax (``adjoint=diffrax.ForwardMode()``);
* by central differences with a 1e-3 relative step.

Measured 2026-12-13 (``python experiments/gradient_bulk_modulus.py 1e-7 1e-9``; the solve takes
8546 step attempts at 1e-9):

    tol 1e-7: forward -2.8949160e-11, central -2.90262e-11
              replay -2.8949160e-11 (16 checkpoints: the same)
              diffrax: default checkpoints -2.9193611e-11, 16 -1.0280224e-11, 1024 -2.8902487e-11,
              every step checkpointed -2.8949160e-11
    tol 1e-9: forward -2.9020439e-11, central -2.90306e-11
              replay -2.9020439e-11 (16 checkpoints: the same)
              diffrax: default checkpoints -7.5808054e-11, 16 -9.1379897e-11, 1024 -5.2897039e-11,
              every step checkpointed -2.9020439e-11

diffrax's recomputation of forward segments in the backward pass (another compiled program,
which rounds differently) can take other adaptive steps on this stiff, kinked system, so the
backward pass differentiates steps the forward pass never took, and the result depends on the
number of checkpoints. With nothing recomputed (every step checkpointed) or with the replay
(recomputations that have no decisions left to flip) the reverse gradient equals forward mode to
every digit, and converges to the central difference.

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

        def rev(adjoint):
            return float(jax.grad(objective)(beta, params, exc, t1, tol, adjoint))

        fwd = float(jax.jacfwd(objective)(beta, params, exc, t1, tol, diffrax.ForwardMode()))
        h = 1e-3 * float(beta)
        fd = (float(objective(beta + h, params, exc, t1, tol, None)) - float(objective(beta - h, params, exc, t1, tol, None))) / (2 * h)
        print(f"tol {tol:g}: forward {fwd:.7e}, central differences (1e-3) {fd:.5e}", flush=True)
        for name, adjoint in [
            ("replay (default)", wecjax.ReplayAdjoint()),
            ("replay, 16 checkpoints", wecjax.ReplayAdjoint(checkpoints=16)),
            ("diffrax default checkpoints", diffrax.RecursiveCheckpointAdjoint()),
            ("diffrax, 16 checkpoints", diffrax.RecursiveCheckpointAdjoint(checkpoints=16)),
            ("diffrax, 1024 checkpoints", diffrax.RecursiveCheckpointAdjoint(checkpoints=1024)),
            ("diffrax, every step checkpointed", diffrax.RecursiveCheckpointAdjoint(checkpoints=200_000)),
        ]:
            print(f"  reverse, {name}: {rev(adjoint):.7e}", flush=True)


if __name__ == "__main__":
    main()
