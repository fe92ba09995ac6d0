"""The outcome of a solve: one code type for :func:`wecjax.simulate`, the Monte Carlo ensembles
and the fused solver's lanes (``BatchedSolution.status``)."""

from __future__ import annotations

import enum

__all__ = ["SimulationResult"]


class SimulationResult(enum.IntEnum):
    """Outcome of a solve, held as integers in ``Solution.result``, ``EnsembleSums.result`` and
    the fused lanes' ``BatchedSolution.status``; ``.message`` says what it means and what to do."""

    SUCCESSFUL = 0
    SOLVER_FAILED = 1
    PISTON_AT_CYLINDER_END = 2
    NONFINITE = 3
    # The fused loop's ``event=`` stops a lane with this code; wecjax's one event is the
    # piston at a cylinder end, so the two names are one code.
    EVENT = 2

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    SimulationResult.SUCCESSFUL: "the solve reached its end time",
    SimulationResult.SOLVER_FAILED: (
        "the solver failed (max_steps reached, step size collapsed or the Newton iteration diverged); "
        "raise max_steps or loosen rtol/atol, and see Solution.stats"
    ),
    SimulationResult.PISTON_AT_CYLINDER_END: (
        "the piston reached the end of the cylinder (a chamber volume fell below 1 % of its rest value): "
        "the end stop is too weak for this sea state, or x_end is too close to the half length"
    ),
    SimulationResult.NONFINITE: "the state became non-finite (NaN or inf) although the solver reported success",
}
