"""The defaults of the ``wecjax`` commands that simulate, in one table each.

The command line (its help texts and the ``--config`` TOML keys), :class:`wecjax.study.StudySettings`
and :class:`wecjax.site.SiteSettings` all read these, so a default is changed in one place. The
keys are the options' names (``--t-start`` is ``t_start``; ``length`` is the cylinder's half
length L, ``cylinder.half_length``). This module imports nothing heavy, so ``--help`` stays fast.
"""

from __future__ import annotations

__all__ = ["OPTIMISE", "RUN", "SIMULATE", "SITE"]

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

SIMULATE: dict = {
    "hs": 4.25,
    "tp": 9.5,
    "duration": 200.0,
    "realizations": 1,
    "seed": 0,
    "scheme": "paper",  # the wave frequencies: the paper's, or "stratified"
    "save_dt": 0.05,  # save interval [s]
    "rtol": 1e-6,  # solver tolerance on scaled states (atol the same)
}

OPTIMISE: dict = {
    "hs": 4.25,
    "tp": 9.5,
    "realizations": 4,  # common random numbers: the same realizations at every design
    "seed": 0,
    "iterations": 15,  # Adam steps
    "lr": 0.05,  # Adam learning rate in the design coordinates
    "duration": 300.0,
    "t_start": 100.0,
    "chunk": 50.0,
    "soft_width": 0.02,  # smoothing width of the soft level counts [m]
    "power_fraction": 0.95,  # target power as a fraction of the reference's
    "ring_weight": 0.5,  # weight of the normalised ring wear in the objective
    "solver": "fused",  # or "diffrax"
    "gradient": "auto",  # with the fused solver: "forward", "reverse", or "auto" (by the number of free parameters)
}
