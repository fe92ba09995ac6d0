"""Cost of the soft crossing counts in the design objective, and of evaluating them in batches of levels.

The design objective (``gradient.py``) folds each 50 s chunk's samples into soft crossing counts
(``wecjax.crossings.soft_crossings``: a sigmoid of (x - level) / width per sample and level, a
``lax.map`` over the levels) for the counts and the pressure-weighted counts (two calls per chunk until 2026-12-23, one call with both weightings since). This times
one call for ``--lanes`` lanes x ``--samples`` samples (vmapped over lanes, as the fold is) with
the default levels of the reference machine (81), alone and with 7 tangents (``jvp`` vmapped, as
``jacfwd`` runs it), for ``batch_size`` 1 (one level at a time, as before 2026-12-18) and each of
``--batch-sizes`` k (k levels at once; the default is 9 since this script's record,
``soft_crossings_2026-12-18.json``). Each figure is the mean of 10 calls after the compile.
Then the streaming fold's two soft sums (counts and pressure-weighted) as two calls against one
call with both weightings (since 2026-12-23), which shares each level's sigmoids.
Printed: ms per call, the ratio against one level at a time, and the largest relative
difference (there should be none beyond rounding).

    python benchmarks/soft_crossings.py [--lanes 4] [--samples 5001] [--batch-sizes 3 9 27] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import wecjax  # noqa: E402
from wecjax import crossings  # noqa: E402
from wecjax import montecarlo as mc  # noqa: E402


def _mean_call(fn, *args, reps=10):
    fn = jax.jit(fn)
    jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(fn(*args))
    return (time.perf_counter() - t0) / reps


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lanes", type=int, default=4)
    p.add_argument("--samples", type=int, default=5001)
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[3, 9, 27])
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    log = sys.stderr if args.json else sys.stdout
    levels = jnp.asarray(mc.default_levels(wecjax.reference_config(), 0.05))
    ts = jnp.linspace(0.0, 0.01 * (args.samples - 1), args.samples)
    x = 0.8 * jnp.sin(2 * jnp.pi * ts / 9.5)[None] * (1 + 0.1 * jnp.arange(args.lanes))[:, None]
    w = jnp.ones((args.lanes, args.samples - 1))
    tangents = jax.random.normal(jax.random.PRNGKey(0), (7, *x.shape))

    def form(batch_size):
        return jax.vmap(lambda xx, ww: crossings.soft_crossings(xx, levels, 0.02, weights=ww, batch_size=batch_size))

    rows = []
    ref = form(1)(x, w)
    for bs in [1, *args.batch_sizes]:
        f = form(bs)
        primal = _mean_call(f, x, w)
        tangent = _mean_call(lambda x, t, f=f: jax.vmap(lambda d: jax.jvp(lambda y: f(y, w), (x,), (d,))[1])(t), x, tangents)
        diff = float(jnp.max(jnp.abs(f(x, w) - ref)) / jnp.max(jnp.abs(ref)))
        rows.append({"batch_size": bs, "primal_ms": primal * 1e3, "tangents7_ms": tangent * 1e3, "max_rel_diff": diff})
    base = rows[0]
    for r in rows:
        r["primal_speedup"] = base["primal_ms"] / r["primal_ms"]
        r["tangents7_speedup"] = base["tangents7_ms"] / r["tangents7_ms"]
        print(
            f"batch_size {r['batch_size']}: {r['primal_ms']:.2f} ms ({r['primal_speedup']:.2f}x), with 7 tangents {r['tangents7_ms']:.2f} ms "
            f"({r['tangents7_speedup']:.2f}x), difference {r['max_rel_diff']:.1e}",
            file=log,
        )
    # The streaming fold's two soft sums (counts, pressure-weighted) as two calls, as before
    # 2026-12-23, against one call with both weightings, which shares the sigmoids.
    w2 = jnp.stack([w, 1e7 * jnp.abs(jnp.cos(ts[:-1]))[None] * w], axis=1)  # (lanes, 2, n - 1)
    two = jax.vmap(
        lambda xx, ww: jnp.stack([crossings.soft_crossings(xx, levels, 0.02, weights=ww[0]), crossings.soft_crossings(xx, levels, 0.02, weights=ww[1])])
    )
    one = jax.vmap(lambda xx, ww: crossings.soft_crossings(xx, levels, 0.02, weights=ww))
    pair = {"two_calls_ms": [], "one_call_ms": []}
    for _ in range(3):  # alternating, on this shared machine
        pair["two_calls_ms"].append(_mean_call(two, x, w2) * 1e3)
        pair["one_call_ms"].append(_mean_call(one, x, w2) * 1e3)
    ra, rb = two(x, w2), one(x, w2)
    pair["max_rel_diff"] = float(jnp.max(jnp.abs(ra - rb) / jnp.maximum(jnp.abs(ra), 1e-300)))
    pair["speedup"] = min(pair["two_calls_ms"]) / min(pair["one_call_ms"])
    print(
        f"counts and pressure: two calls {min(pair['two_calls_ms']):.2f} ms, one call {min(pair['one_call_ms']):.2f} ms "
        f"(fastest of 3 each, {pair['speedup']:.2f}x), difference {pair['max_rel_diff']:.1e}",
        file=log,
    )
    if args.json:
        print(json.dumps({"lanes": args.lanes, "samples": args.samples, "levels": int(levels.shape[0]), "rows": rows, "two_weightings": pair}, indent=1))


if __name__ == "__main__":
    main()
