import os

import jax

jax.config.update("jax_enable_x64", True)
# The wecjax command keeps JAX's compilation cache in the user's cache folder; tests that call
# cli.main in this process must not write there (tests/test_cli.py checks the cache itself).
os.environ["WECJAX_COMPILE_CACHE"] = "off"

import pytest  # noqa: E402

import wecjax  # noqa: E402


@pytest.fixture(scope="session")
def params():
    """The reference machine (L = 2.5 m, V = 0.1005 m^3)."""
    return wecjax.reference_config()


@pytest.fixture(scope="session")
def hydro():
    return wecjax.hemisphere(5.0, rho=1025.0, g=9.81)
