"""The process-wide XLA state the fused solver can use: loop kernels on CPU.

This is the one place wecjax asks for global process state. Asking changes how fast a fused
solve runs and how XLA orders its arithmetic, so results differ in the last digits, which the
adaptive steps carry to the size of the tolerance (a level crossing can flip). No solver setting
depends on it (:mod:`wecjax.fused.presets`), and a study records it in its fingerprint, so a
study is never resumed in the other state.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp

__all__ = ["request_loop_kernels", "loop_kernels_active", "LOOP_KERNEL_OPTION", "YNN_OFF"]

# XLA's CPU backend compiles a while loop as one kernel (SmallWhileLoopHoistingPass: the loop
# becomes a call emitted whole, without the thunk runtime's dispatch of each kernel) when the
# bytes its body and condition access are under this backend option, default 1024, and it holds
# no scatter, sort, custom call (LAPACK) or Eigen dot. It is read from XLA_FLAGS once, when the
# backend starts.
LOOP_KERNEL_OPTION = "xla_cpu_small_while_loop_byte_threshold"
# XLA's CPU backend hands some dots, element-wise and reduce subgraphs to the YNNPACK library as
# custom fusions, which the hoisting pass refuses. A fused step's mat-vecs under forward mode
# (a tangent per design parameter) become such fusions, so its loop would run kernel by kernel;
# request_loop_kernels turns them off.
YNN_OFF = "--xla_cpu_experimental_ynn_fusion_type=-individual_dot,-dot,-eltwise,-reduce"


def request_loop_kernels(threshold: int = 1 << 30, environ=None) -> bool:
    """Ask XLA's CPU backend to compile every while loop that accesses fewer than ``threshold``
    bytes per iteration, and has no scatter, sort or custom call, as one kernel: the fused
    solver's inner loops (:attr:`Batching.steps_per_write`) then run without the runtime's
    kernel-by-kernel dispatch, which is most of a small batch's time (the performance page has
    the measurements). Such a loop runs on one thread, so a user's loop over large arrays that XLA
    would have split across threads can get slower, which is why the library does not ask on
    import; ``wecjax run``, ``optimise`` and ``site`` do. Results change by rounding (see the
    module docstring).

    It adds ``xla_cpu_small_while_loop_byte_threshold=<threshold>`` to the backend options of
    ``XLA_FLAGS`` in ``environ`` (default ``os.environ``, which processes started later, e.g.
    Dask workers, inherit): a ``--xla_backend_extra_options=`` of its own, or appended to the
    one ``XLA_FLAGS`` already has (whose threshold, if it sets one, is kept). It also turns off
    XLA's YNNPACK fusions (:data:`YNN_OFF`), which the hoisting refuses and which forward-mode
    tangents of the step's mat-vecs become (unless ``XLA_FLAGS`` already sets
    ``--xla_cpu_experimental_ynn_fusion_type``). It takes effect only in processes whose JAX
    backend has not started yet: call it before the first JAX computation; with the default
    ``environ`` and a backend already running it changes nothing and returns False. Otherwise
    it returns True. :func:`loop_kernels_active` says whether the running backend took it.
    """
    if not (isinstance(threshold, int) and threshold > 0):
        raise ValueError(f"threshold must be a positive number of bytes, got {threshold!r}")
    if environ is None:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():  # too late for this process's backend
            return False
        environ = os.environ
    words = environ.get("XLA_FLAGS", "").split()
    if not any(w.startswith("--xla_cpu_experimental_ynn_fusion_type") for w in words):
        words.append(YNN_OFF)
    option = f"{LOOP_KERNEL_OPTION}={threshold}"
    extra = "--xla_backend_extra_options="
    at = [i for i, w in enumerate(words) if w.startswith(extra)]
    if not at:
        words.append(extra + option)
    elif not any(LOOP_KERNEL_OPTION in words[i] for i in at):  # joins the last one, which XLA reads
        words[at[-1]] = f"{words[at[-1]]},{option}" if words[at[-1]] != extra else extra + option
    environ["XLA_FLAGS"] = " ".join(words)
    return True


def loop_kernels_active() -> bool:
    """Whether this process's CPU backend compiles loops as one kernel (:func:`request_loop_kernels`):
    compiles a scatter-free loop over 2048 floats (16 kB a pass, above XLA's default threshold)
    and looks for the hoisted call in the compiled program."""

    def loop(x):
        return jax.lax.while_loop(lambda c: c[1] < 3, lambda c: (jnp.sin(c[0]) * 1.5, c[1] + 1), (x, 0))[0]

    text = jax.jit(loop).lower(jax.ShapeDtypeStruct((2048,), jnp.float32)).compile().as_text()
    return "xla_cpu_small_call" in text
