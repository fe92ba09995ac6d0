"""The defaults of ``wecjax run`` and ``wecjax site``, in one table each.

The command line (its help texts and the ``--config`` TOML keys), :class:`wecjax.study.StudySettings`
and :class:`wecjax.site.SiteSettings` all read these, so a default is changed in one place. The
keys are the options' names (``--t-start`` is ``t_start``; ``length`` is the cylinder's half
length L, ``cylinder.half_length``). This module imports nothing heavy, so ``--help`` stays fast.
"""

from __future__ import annotations

__all__ = ["RUN", "SITE"]

RUN: dict = {
    "hs": 4.25,  # significant wave height [m]
    "tp": 9.5,  # peak period [s]
    "length": 2.5,  # cylinder half length L [m]: the paper's reference, wecjax.config.PAPER (tests/test_cli.py checks they agree)
    "volume": None,  # cylinder volume [m^3]; None: the reference's 0.100531
    "realizations": 16,
    "batch": 8,  # realizations per batch, each saved when done
    "seed": 0,
    "duration": 1500.0,  # simulated time [s]
    "t_start": 500.0,  # statistics start [s]
    "chunk": 50.0,  # streaming chunk [s]
    "solver": "fused",  # or "diffrax"
    "spectrum": "bretschneider",  # or "jonswap"
    "gamma": 3.3,  # JONSWAP peak enhancement
}

SITE: dict = {
    "realizations": 8,  # per sea state
    "duration": 1500.0,
    "t_start": 500.0,
    "chunk": 50.0,
    "seed": 0,
    "cut_out_hs": None,  # Hm0 [m] above which the machine is locked; None: never
    "wear_limit": 1e-4,  # bore wear depth [m] that ends the cylinder's life (the H9 tolerance of the 160 mm bore)
    "model": "compressible",
    "spectrum": "bretschneider",
    "gamma": 3.3,
}
