"""What a reverse-mode (adjoint) sweep over the fused steps could cost, from its parts.

The design gradient by forward mode (``wecjax.design.value_and_grad`` with a ``FusedSolver``)
carries one tangent per design parameter through every Newton iteration of every step: per
step, (implicit stages x iterations) Jacobian-vector products of the right-hand side with P
tangents. A discrete adjoint would replace them, in a backward sweep over the stored steps, by
as many vector-Jacobian products with one cotangent (the transposed iterations), after the
forward solve. So, per iteration of the stage equations, forward mode pays one P-tangent JVP
where an adjoint pays one VJP, and the adjoint can only be the cheaper gradient if

    VJP (1 cotangent)  <  JVP (P tangents) - (what storing and reloading a step costs).

This script times, in the fused loop's batch-last layout (vectors (n, B)), with the design's
batch (``--batch``, default 4 realizations) and P = ``--tangents`` (7, the design's
parameters): one rhs evaluation, one JVP with P tangents (in the states and the parameters)
and one VJP with one cotangent (residuals included; cotangents of the states and the
parameters), each ``--reps`` times in a compiled loop.

    python benchmarks/adjoint_bound.py [--batch 4] [--tangents 7] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import wecjax  # noqa: E402
from wecjax.model import Compressible  # noqa: E402
from wecjax.params import traced_floats  # noqa: E402
from wecjax.simulate import sea_excitation  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from profile_fused import loop_time  # noqa: E402  (the same timing as the step profile)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--tangents", type=int, default=7)
    p.add_argument("--reps", type=int, default=5000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    params, model = wecjax.reference_config(), Compressible()
    B, P = args.batch, args.tangents
    scale = model.state_scale(params)
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    exc = jax.vmap(lambda k: sea_excitation(k, wecjax.SeaState(4.25, 9.5), params.body, 20.0))(keys)
    ts = jnp.full((B,), 10.0)

    prm = traced_floats(params)

    def rhs(t, u, e, q):
        return model.rhs(t, u * scale, (q, e)) / scale

    # (n, B) -> (n, B), as in batched.integrate_batch; the parameters are shared by the lanes.
    f_b = jax.vmap(rhs, in_axes=(0, 1, 0, None), out_axes=1)
    u0 = jnp.broadcast_to(model.initial_state(params) / scale, (B, scale.shape[0])).T * (
        1 + 0.01 * jax.random.normal(jax.random.PRNGKey(1), (scale.shape[0], B))
    )
    du = jax.random.normal(jax.random.PRNGKey(2), (P, *u0.shape))
    # Tangents in the states and in every parameter (the design's reach most of them).
    leaves, tree = jax.tree_util.tree_flatten(prm)
    dq = jax.tree_util.tree_unflatten(tree, [jax.random.normal(jax.random.PRNGKey(3 + i), (P, *jnp.shape(x))) * 1e-3 * x for i, x in enumerate(leaves)])

    def jvp_p(u):
        _, tangents = jax.vmap(lambda d, q: jax.jvp(lambda v, r: f_b(ts, v, exc, r), (u, prm), (d, q)))(du, dq)
        return u + 1e-12 * jnp.sum(tangents, axis=0)

    def vjp_1(u):
        _, back = jax.vjp(lambda v, r: f_b(ts, v, exc, r), u, prm)
        bu, bq = back(u)
        return u + 1e-12 * (bu + sum(jnp.sum(x) for x in jax.tree_util.tree_leaves(bq)))

    times = {
        "rhs": loop_time(lambda u: u + 1e-12 * f_b(ts, u, exc, prm), u0, args.reps),
        f"jvp, {P} tangents": loop_time(jvp_p, u0, args.reps),
        "vjp, 1 cotangent": loop_time(vjp_1, u0, args.reps),
    }
    base = times["rhs"]
    for name, t in times.items():
        print(f"  {name:18s} {t * 1e6:7.2f} us  ({t / base:4.2f}x the rhs)", file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(
            json.dumps(
                {
                    "batch": B,
                    "tangents": P,
                    "us": {k: v * 1e6 for k, v in times.items()},
                    "vjp_over_jvp": times["vjp, 1 cotangent"] / times[f"jvp, {P} tangents"],
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
