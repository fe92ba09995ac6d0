"""The fused solver's configurations in use, one line each.

``RUN`` is ``FusedSolver()``: what ``wecjax run`` runs for the compressible model at its 1e-6
(and at any tolerance of 2e-5 and tighter). :func:`for_model` picks a preset by model and
tolerance; the measurements behind each choice are decision records on the documentation site.
"""

from __future__ import annotations

import dataclasses

from .solver import BalancedValves, FusedSolver, MatrixReuse, Newton, Reverse, StepController

__all__ = ["RUN", "RUN_LOOSE", "INCOMPRESSIBLE", "OPTIMISE", "OPTIMISE_REVERSE", "LOOSE_ABOVE", "for_model"]

# The compressible model at 2e-5 and tighter: Kvaerno4, 3 valve-aware Newton iterations, fresh matrices.
RUN = FusedSolver()
# Looser than 2e-5: Kvaerno3, 5 iterations landing each valve on its balance, samples checked across
# switches, the filtered error estimate, X and V held to a tenth of the tolerance, matrices kept within 1.5x.
RUN_LOOSE = FusedSolver(
    method="kvaerno3",
    newton=Newton(iterations=5, valves=BalancedValves()),
    controller=StepController(filter_error=True, state_tolerance_factors=((0, 0.1), (1, 0.1))),
    matrix_reuse=MatrixReuse(factor=1.5, steps=32),
)
# The incompressible model: Kvaerno3 (Kvaerno4's steps cannot cross its stick band's edge).
INCOMPRESSIBLE = FusedSolver(method="kvaerno3")
# Design gradients: Kvaerno3 without the valve-aware iteration (each iteration costs less under tangents).
OPTIMISE = FusedSolver(method="kvaerno3", newton=Newton(valves=None))
OPTIMISE_REVERSE = dataclasses.replace(OPTIMISE, differentiation=Reverse())

# Tolerances above this get RUN_LOOSE (below it Kvaerno4 with fresh matrices is the faster).
LOOSE_ABOVE = 2e-5


def for_model(model_name: str, rtol: float) -> FusedSolver:
    """The preset ``wecjax run`` uses for ``model_name`` ("compressible" or "incompressible") at
    tolerance ``rtol``: :data:`INCOMPRESSIBLE`, or for the compressible model :data:`RUN` at
    :data:`LOOSE_ABOVE` and tighter and :data:`RUN_LOOSE` above it."""
    if model_name not in ("compressible", "incompressible"):
        raise ValueError(f"model_name must be 'compressible' or 'incompressible', got {model_name!r}")
    if model_name == "incompressible":
        return INCOMPRESSIBLE
    return RUN_LOOSE if rtol > LOOSE_ABOVE else RUN
