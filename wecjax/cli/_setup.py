"""The process state the ``wecjax`` command sets up before a command runs: float64, JAX's
compilation cache, the CPU devices and, for the commands whose fused solves use them, XLA's
whole-loop kernels. Requested here and nowhere else."""

from __future__ import annotations

import os
import sys

from ._inputs import UsageError


def compilation_cache_dir(environ=os.environ) -> str | None:
    """Where the ``wecjax`` command keeps JAX's persistent compilation cache, or None for none.

    ``WECJAX_COMPILE_CACHE`` names the folder; "off" (or "0", or empty) turns the cache off.
    Unset, it is ``$XDG_CACHE_HOME/wecjax/xla`` (``~/.cache/wecjax/xla``), unless JAX's own
    ``JAX_COMPILATION_CACHE_DIR`` is set, which is then left to JAX. The cache holds at most
    1 GiB (about 2000 programs; the least recently used go first). A compiled program is
    reused whenever the same function, shapes, settings, JAX version and machine come again
    (the machine's and the sea's values are traced, so another sea state or cylinder volume
    reuses it; another cylinder length changes the number of bore levels ``wecjax run`` uses),
    so a second ``wecjax run`` skips most of its compile time.
    """
    value = environ.get("WECJAX_COMPILE_CACHE")
    if value is not None:
        return None if value.strip().lower() in ("", "0", "off", "false", "no") else value
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "wecjax", "xla")


def loop_kernels_wanted(environ=os.environ) -> bool:
    """Whether ``wecjax run`` asks XLA to compile the fused solver's inner loops as one
    kernel each (:func:`wecjax.fused.request_loop_kernels`): yes, unless
    ``WECJAX_LOOP_KERNELS`` is "off" (or "0", or empty)."""
    return environ.get("WECJAX_LOOP_KERNELS", "on").strip().lower() not in ("", "0", "off", "false", "no")


def setup_jax(args=None):
    """Set up JAX for the command ``args`` names, before its backend starts."""
    import jax
    from jax._src import xla_bridge

    from ..fused import request_loop_kernels

    # Commands whose fused solves use the inner loops (Batching.steps_per_write) set loop_kernels.
    if getattr(args, "loop_kernels", False) and loop_kernels_wanted():
        request_loop_kernels()  # read when the backend starts (none if it has); LocalCluster workers inherit it
    jax.config.update("jax_enable_x64", True)
    cache = compilation_cache_dir()
    if cache is not None:
        try:
            os.makedirs(cache, exist_ok=True)
        except OSError as err:
            print(f"wecjax: no compilation cache ({err}); set WECJAX_COMPILE_CACHE to a writable folder or to off", file=sys.stderr)
        else:
            jax.config.update("jax_compilation_cache_dir", cache)
            if jax.config.jax_compilation_cache_max_size < 0:  # JAX's default: unbounded
                jax.config.update("jax_compilation_cache_max_size", 1 << 30)  # 1 GiB, least recently used evicted
            os.environ["JAX_COMPILATION_CACHE_DIR"] = cache  # Dask LocalCluster workers inherit it
    devices = getattr(args, "devices", None)
    if devices is None or getattr(args, "workers", None) is not None or getattr(args, "scheduler", None) is not None:
        return
    if devices < 0:
        raise UsageError("--devices must be >= 0 (0: one per core)")
    n = (os.cpu_count() or 1) if devices == 0 else devices
    if xla_bridge.backends_are_initialized():  # e.g. main() called from a process that already used JAX
        if devices != 0 and jax.local_device_count() != n:  # said only when asked for explicitly
            print(
                f"wecjax: JAX is already initialised with {jax.local_device_count()} device(s); --devices {devices} cannot change that in this process",
                file=sys.stderr,
            )
        return
    jax.config.update("jax_num_cpu_devices", n)  # no computation has run yet, so this still takes effect
