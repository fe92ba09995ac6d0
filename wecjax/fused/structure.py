"""What the fused integrator may know about a model's Jacobian besides its rhs, as one bundle.

Every part is optional; each one the solver asks for (:class:`~wecjax.fused.FusedSolver`'s
``newton.valves``, ``linear_block`` and ``model_jacobian``) makes a step cheaper or its Newton
iteration surer without changing what the step converges to.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

__all__ = ["LowRank", "Structure"]


class LowRank(NamedTuple):
    """Switching laws in the rhs (check valves): d rhs/du = (a part that varies slowly) +
    a diag(kappa) b^T, where the slopes kappa may jump.

    Attributes:
        jacobian: ``jacobian(u, args) -> (kappa, a, b)``, shapes (m,), (n, m), (n, m).
        switches: ``switches(u, args) -> (kappa, s)``, evaluated at every Newton iteration:
            kappa alone, and the switching functions s (m,) (kappa_k's law changes where s_k
            crosses zero, s_k > 0 on the side where kappa_k is nonzero, b_k = d s_k / du: for a
            check valve, its pressure drop); None: ``(jacobian(u, args)[0], None)``, no switches.
        balance: ``balance(c, g, args) -> q`` (m,), the laws' flows at their balance with a
            linear compliance, q_k = law_k(c_k + g_k q_k), g_k <= 0 (for a check valve
            :func:`wecjax.pto.valve_balance`), for :class:`~wecjax.fused.BalancedValves`; or None.
        support: static, for each column k the states (rows) in which a_k and b_k may be
            nonzero, as a tuple of tuples of ints; or None (dense).
    """

    jacobian: Callable
    switches: Callable | None = None
    balance: Callable | None = None
    support: tuple | None = None


class Structure(NamedTuple):
    """The structure of a model's Jacobian that :func:`~wecjax.fused.integrate_batch` can use.

    Attributes:
        low_rank: the switching laws' :class:`LowRank` term, or None.
        linear_block: a :class:`wecjax.model.LinearBlock` (states linear with constant
            coefficients, felt through one state each way), or None.
        jacobian: ``jacobian(t, u, args) -> (n, n)`` formed by hand (cheaper than forward-mode
            tangents through the rhs), or None.
    """

    low_rank: LowRank | None = None
    linear_block: object = None
    jacobian: Callable | None = None
