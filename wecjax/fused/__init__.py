"""The fused ensemble solver: a lane-batched stiff integrator whose whole ensemble advances in
one XLA while loop, with forward- and reverse-mode derivatives.

Its parts, one job a module (``wecjax/fused/README.md`` says what each gains over its diffrax
counterpart):

* :mod:`~wecjax.fused.solver`: :class:`FusedSolver` and its strategy objects, and
  :mod:`~wecjax.fused.presets`, the configurations in use;
* :mod:`~wecjax.fused.tableaus`: the methods (diffrax's Kvaerno tableaus, two Rosenbrock methods);
* :mod:`~wecjax.fused.linalg`: small matrices across lanes, batch axis last;
* :mod:`~wecjax.fused.newton`: the valve-aware Newton iteration of an implicit stage;
* :mod:`~wecjax.fused.sensitivity`: a stage's tangent, the staggered corrector;
* :mod:`~wecjax.fused.stages`: one step's stages and error estimate;
* :mod:`~wecjax.fused.loop`: the step controller, the dense output and the loop
  (:func:`integrate_batch`);
* :mod:`~wecjax.fused.adjoint`: reverse mode, the discrete adjoint;
* :mod:`~wecjax.fused.xla`: the one piece of process-wide state (loop kernels on CPU).
"""

from . import adjoint as adjoint  # reverse mode (integrate_batch imports it when asked)
from . import presets
from .linalg import block_inverse, inverse, jacobian_pass, matvec
from .loop import BatchedSolution, integrate_batch
from .structure import LowRank, Structure
from .solver import (
    BalancedValves,
    Batching,
    CutValves,
    Forward,
    FusedSolver,
    MatrixReuse,
    Newton,
    Reverse,
    StepController,
    TangentValves,
    Valves,
)
from .xla import loop_kernels_active, request_loop_kernels

__all__ = [
    "FusedSolver",
    "Newton",
    "Valves",
    "TangentValves",
    "CutValves",
    "BalancedValves",
    "StepController",
    "MatrixReuse",
    "Forward",
    "Reverse",
    "Batching",
    "presets",
    "integrate_batch",
    "BatchedSolution",
    "Structure",
    "LowRank",
    "inverse",
    "block_inverse",
    "matvec",
    "jacobian_pass",
    "request_loop_kernels",
    "loop_kernels_active",
]
