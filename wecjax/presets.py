"""Named machines: dotted-path overrides of the reference configuration.

``wecjax run|simulate|config|optimise --preset NAME`` starts from one of these; its options and
``--set`` override it. In Python, ``reference_config(overrides=preset("paper"))``. This module imports nothing heavy, so the command line can list
the presets before JAX starts.
"""

from __future__ import annotations

__all__ = ["PRESETS", "preset"]

PRESETS: dict[str, dict] = {
    "reference": {
        "description": "the reference machine (the defaults): a PTO at 0.63 of the power-optimal force at Hs = 4.25 m",
        "overrides": {},
    },
    "paper": {
        "description": (
            "the machine the paper most likely simulated, fitted by gradient descent to Fig. 15 and Table 1 "
            "(experiments/paper_fit.py, docs/hfo.md): a PTO at 1.6 times the power-optimal force, 45 MPa HP pressure"
        ),
        # experiments/records/paper_fit/fit.json: the fitted values (rounded to 3 digits) and the
        # accumulator state of that machine (pre-charge at a third of its pilot run's HP pressure,
        # started at its mean HP pressure)
        "overrides": {
            "motor.generator_damping": 189.0,
            "oil.bulk_modulus": 0.997e9,
            "hp.precharge_pressure": 14.7e6,
            "hp.initial_pressure": 44.8e6,
        },
    },
}


def preset(name: str) -> dict[str, float]:
    """The overrides {dotted path: value} of the named machine in :data:`PRESETS`."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; known: {sorted(PRESETS)}")
    return dict(PRESETS[name]["overrides"])
