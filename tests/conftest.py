import os
import shutil
import tempfile

# XLA's newer (MLIR) fusion emitters compile the suite's large programs 1.4-1.5x slower than
# the older emitters (a diffrax reverse-mode design gradient: 26.6 s against 18.3 s; a fused
# ensemble: 7.5 against 4.9 s) for the same speed of the compiled code, and most of the suite's
# time is compiling. This only changes which code generator XLA uses, so results differ in
# rounding; the wecjax command and a user's process keep XLA's default. Read when the backend
# starts, so set before anything computes.
if "--xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_cpu_use_fusion_emitters=false".strip()

# Each pytest-xdist worker on a CPU of its own, before JAX starts: XLA's CPU runtime sizes its
# thread pool from the CPUs a process may use, and two workers whose pools share both CPUs hand
# the small kernels of the suite's programs to each other's cores (wecjax.cluster pins Dask
# workers for the same reason). The processes a test starts inherit their worker's CPU.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if _WORKER.startswith("gw") and hasattr(os, "sched_setaffinity") and os.environ.get("WECJAX_TEST_PIN", "1") != "0":
    _CPUS = sorted(os.sched_getaffinity(0))
    if len(_CPUS) >= 2:
        os.sched_setaffinity(0, {_CPUS[int(_WORKER[2:]) % len(_CPUS)]})

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
# The wecjax command keeps JAX's compilation cache in the user's cache folder; tests that call
# cli.main in this process must not write there (tests/test_cli.py checks the cache itself).
os.environ["WECJAX_COMPILE_CACHE"] = "off"
# Nor may cli.main change XLA_FLAGS of this process (and so every program compiled after it):
# the loop-kernel request is tested in a fresh process (test_fused.py).
os.environ["WECJAX_LOOP_KERNELS"] = "off"

# Most of the suite's time is XLA compiling, and several tests compile the same programs in
# different processes: both pytest-xdist workers (a module's tests are spread over them), Dask
# workers and the fresh processes some tests start. They share one persistent compilation cache
# for the run: a temporary folder made by the first process that loads this file (the xdist
# controller), inherited by the others through the environment, and removed by its maker at
# the end. Programs that compile in under a second are not written. A test that counts compiles
# counts loads from this cache as well (test_wear.py).
_CACHE = os.environ.get("WECJAX_TEST_XLA_CACHE")
_MADE_HERE = _CACHE is None
if _MADE_HERE:
    _CACHE = os.environ["WECJAX_TEST_XLA_CACHE"] = tempfile.mkdtemp(prefix="wecjax-pytest-xla-")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "1.0"

# Start the backend now, with JAX's one CPU device: a test that calls cli.main (whose --devices
# default asks for one device per core before anything has computed) must not turn the rest of
# its pytest worker into a two-device process, where every ensemble runs sharded, compiles
# other programs and rounds differently from the tests written for one device.
jax.devices()

import pytest  # noqa: E402

import wecjax  # noqa: E402


def pytest_sessionfinish(session, exitstatus):
    if _MADE_HERE:
        shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def params():
    """The reference machine (L = 2.5 m, V = 0.1005 m^3)."""
    return wecjax.reference_config()


@pytest.fixture(scope="session")
def hydro():
    return wecjax.hemisphere(5.0, rho=1025.0, g=9.81)
