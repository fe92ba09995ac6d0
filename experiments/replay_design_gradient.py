"""Reproducer: the design objective's diffrax gradient over batches of realizations, finished or not.

``wecjax.design.value_and_grad``'s default differentiates the diffrax solves with
``wecjax.ReplayAdjoint``. Before the replay had its own stopping rule for the stage solves
(``wecjax.adjoint.ReplayChord``, 2026-12-23), a replayed step could fail where the forward
pass had converged, by a last-digit difference between the two compiled programs.

Measured 2026-12-23 (AMD EPYC, one pinned CPU each, XLA's defaults; 8 realizations x 200 s,
statistics from 50 s, 50 s chunks, rtol = atol = 1e-6, Hs 4.25 m, Tp 9.5 s, keys
``jax.random.split(PRNGKey(100 + batch), 8)``), ``python experiments/replay_design_gradient.py 8 200 8``:

- at 323fe68 (diffrax's ``VeryChord`` rule in the replay): batch 2 stopped with lineax's
  "A linear solver received non-finite (NaN or inf) input" in the backward pass
  (``_replayed_solve_bwd``); the other 7 finished;
- at f00b533 (the replay's rule): all 8 finished, with the same objective values to every
  printed digit.

Each batch takes 45-60 s after a compile of about a minute.
"""

import sys
import time

import equinox as eqx
import jax
import numpy as np

import wecjax
from wecjax import design as dz
from wecjax import montecarlo

jax.config.update("jax_enable_x64", True)


def main(n=8, duration=200.0, batches=8):
    params = wecjax.reference_config()
    settings = montecarlo.StreamSettings(duration=duration, t_start=50.0, chunk=50.0, soft_width=0.05)
    obj = dz.WearObjective(
        sea_states=(wecjax.SeaState(4.25, 9.5),), weights=(1.0,), levels=np.linspace(-1.5, 1.5, 31), settings=settings, penalty=dz.Penalty(power_target=1e5)
    )
    design = dz.Design.of(params)
    grad = eqx.filter_jit(lambda d, k: dz.value_and_grad(d, k, obj, params))
    start = time.perf_counter()
    stopped = 0
    for batch in range(batches):
        keys = jax.random.split(jax.random.PRNGKey(100 + batch), n)
        try:
            (j, aux), g = grad(design, keys)
        except Exception as e:  # a failed replay can stop the program (lineax's error_if)
            stopped += 1
            print(f"batch {batch}: stopped, {type(e).__name__}: {str(e).splitlines()[0][:90]}", flush=True)
            continue
        finite = all(np.isfinite(float(v)) for v in g.u.values())
        print(f"batch {batch}: J {float(j):.10f}, failed {int(aux['failed'])}, gradient finite {finite}, {time.perf_counter() - start:.0f} s", flush=True)
        stopped += not finite
    print(f"{stopped} of {batches} batches without a finite gradient")


if __name__ == "__main__":
    main(*(int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])) if len(sys.argv) > 3 else ())
