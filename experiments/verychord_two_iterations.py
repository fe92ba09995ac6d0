"""Reproducer: diffrax 0.7.2's ``VeryChord`` stops every stage solve after two iterations.

Its ``terminate`` reports a divergence at the second iteration unless the iterate has converged
by its ``kappa`` test (or the update is at rounding level), so a stage that a third iteration
would have converged fails, and the step is rejected. diffrax's pull request 754 (merged after
0.7.2, the latest release on 2026-12-23) reports a divergence only where the iteration
diverges (rate > 2) and iterates on otherwise, up to ``root_find_max_steps``.
``wecjax.solvers.IteratingChord`` is that rule, as a subclass, and
``wecjax.solvers.kvaerno3(root_find_max_steps=10)`` the Kvaerno3 that uses it with diffrax's
limit of 10 iterations per stage (``kvaerno3()`` allows 3).

This matters for wecjax's diffrax path (``wecjax.simulate`` with its default ``Kvaerno3``, the
diffrax ensemble statistics, the design gradient's default), not for the fused solver (``wecjax
run``, ``wecjax optimise``), which has its own Newton iteration. It is also why the reverse-mode
replay has its own stopping rule (``wecjax.adjoint.ReplayChord``): an accepted step can sit on
the edge of the two-iteration test.

Measured 2026-12-23 (AMD EPYC, one pinned CPU, ``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``;
the reference machine from rest, Hs 4.25 m, Tp 9.5 s, seed 0; walls are single second calls and
noisy):

| duration, tolerance | diffrax 0.7.2: accepted, rejected, wall (two runs) | the rule of PR 754 | largest difference / state scale |
|---|---|---|---|
| 4 s, 1e-9 | 8028, 628, 0.61 / 0.50 s | 7387, 223, 0.52 / 0.57 s | 1.1e-7 |
| 20 s, 1e-6 | 3031, 749, 0.21 / 0.19 s | 2513, 370, 0.23 / 0.15 s | 2.4e-4 |
| 20 s, 1e-7 | 5809, 1028, 0.46 / 0.35 s | 4961, 413, 0.34 / 0.30 s | 6.4e-6 |

So 0.76-0.88x the step attempts at the same tolerance (the step counts repeat exactly; the
walls of single calls this short do not settle which is faster). On 300 s solves at 1e-6
(docs/decisions.md, "The diffrax path's stage solves"), it is faster for one realization
per process (1.23x, 0.79x the steps) but slower for eight vmapped ones
(0.83x): under ``vmap`` a stage solve iterates until every lane has stopped. With at most 3
iterations per stage (``kvaerno3()``'s default): 1.15x for one, about 1.0x for eight. So it is
an option (``solver=wecjax.solvers.kvaerno3()``), not ``simulate``'s default.

Run: ``python experiments/verychord_two_iterations.py``.
"""

import time

import diffrax
import jax
import numpy as np

import wecjax
from wecjax.solvers import kvaerno3

jax.config.update("jax_enable_x64", True)


def main():
    params = wecjax.reference_config()
    scale = np.asarray(wecjax.Compressible().state_scale(params))
    solvers = {"diffrax 0.7.2": diffrax.Kvaerno3(), "PR 754's rule": kvaerno3(root_find_max_steps=10)}
    for t1, tol in ((4.0, 1e-9), (20.0, 1e-6), (20.0, 1e-7)):
        exc = wecjax.sea_excitation(jax.random.PRNGKey(0), wecjax.SeaState(4.25, 9.5), params.body, t1)
        ys = []
        for name, solver in solvers.items():
            f = jax.jit(lambda e, solver=solver: wecjax.simulate(params, e, t1=t1, save_dt=0.25, rtol=tol, atol=tol, solver=solver, max_steps=100_000))
            jax.block_until_ready(f(exc).ys)
            start = time.perf_counter()
            sol = f(exc)
            jax.block_until_ready(sol.ys)
            wall = time.perf_counter() - start
            ys.append(np.asarray(sol.ys))
            print(
                f"{t1:5.1f} s, {tol:.0e}  {name:14s} ok {bool(sol.ok)}  accepted {int(sol.num_accepted_steps):6d}  "
                f"rejected {int(sol.num_rejected_steps):5d}  wall {wall:.2f} s",
                flush=True,
            )
        print(f"      largest difference / state scale: {float(np.max(np.abs(ys[0] - ys[1]) / scale)):.1e}")


if __name__ == "__main__":
    main()
