"""Solvers for diffrax, written for small stiff systems: Rosenbrock (linearly implicit) methods,
and a root finder for the stage solves of diffrax's implicit methods (:func:`kvaerno3`).

A Rosenbrock method replaces the Newton iterations of an implicit Runge-Kutta method with a
fixed number of linear solves against one matrix per step, W = I / (h gamma) - J with J the
Jacobian at the step's start. For the 13-state WEC model the Newton loops of Kvaerno3 (three
implicit stages, each a nested while loop, masked lane by lane under vmap) are a large part
of the cost of a step; a Rosenbrock step is straight-line code: one Jacobian (forward-mode,
with the time derivative as one more tangent), one LU factorisation and s triangular solves.

Stage equations (Hairer & Wanner, Solving ODEs II, section IV.7, in the form of Sandu et al.
1997 and the KPP code):

    (I / (h gamma) - J) u_i = f(t0 + alpha_i h, y0 + sum_{j<i} a_ij u_j)
                              + sum_{j<i} (c_ij / h) u_j + h gamma_i df/dt(t0, y0)
    y1 = y0 + sum_i m_i u_i,     error = sum_i e_i u_i.

Methods:

* :class:`Rodas3` (Sandu, Verwer, Blom, Spee, Carmichael & Potra 1997, "Benchmarking stiff
  ODE solvers for atmospheric chemistry problems II: Rosenbrock solvers", Atmos. Environ.
  31, 3459): 4 stages, order 3, L-stable and stiffly accurate, embedded order 2.
* :class:`Ros3p` (Lang & Verwer 2001, BIT 41, 731): 3 stages, order 3, A-stable
  (|R(inf)| = 0.73), embedded order 2.

Dense output is the cubic Hermite interpolant of (y0, f0, y1, f1), like diffrax's Kvaerno
solvers.

Limits (measured): these are for forward runs. Reverse-mode
gradients through ``wecjax.montecarlo.wear_statistics`` with them came out NaN (a single
``simulate`` solve differentiates fine; the cause was not found), so the design code keeps
Kvaerno3, whose implicit stages are differentiated by the implicit function theorem. A
Rosenbrock step also freezes the Jacobian over the step, and across the valve and
stick-slip kinks its error estimate can miss what a Newton iteration would correct: compare
the wear-profile error at equal tolerance in the work-precision benchmark before relying on
one. The states must be one flat array (wecjax's scaled state vector). ``tests/test_solvers.py``
checks the order of both methods on a problem with a closed-form solution and against Kvaerno3
on the WEC model.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import equinox.internal as eqxi
import lineax as lx
import optimistix as optx

__all__ = ["RosenbrockTableau", "Rodas3", "Ros3p", "IteratingChord", "GaussJordan", "kvaerno3", "kvaerno3_gauss_jordan", "value_and_jacobians"]


class RosenbrockTableau:
    """Coefficients in the form of the module docstring: gamma (the diagonal), a and c (strictly
    lower triangular, s x s), alpha and gamma_i (s), m and e (s; e = m - m_embedded)."""

    def __init__(self, *, gamma, a, c, alpha, gamma_i, m, e, order):
        self.gamma = float(gamma)
        self.a = np.asarray(a, float)
        self.c = np.asarray(c, float)
        self.alpha = np.asarray(alpha, float)
        self.gamma_i = np.asarray(gamma_i, float)
        self.m = np.asarray(m, float)
        self.e = np.asarray(e, float)
        self.order = int(order)
        s = self.m.shape[0]
        for name, arr in (("a", self.a), ("c", self.c)):
            if arr.shape != (s, s) or np.any(np.triu(arr) != 0):
                raise ValueError(f"{name} must be strictly lower triangular, {s} x {s}")
        self.stages = s


_RODAS3 = RosenbrockTableau(
    gamma=0.5,
    a=[[0, 0, 0, 0], [0, 0, 0, 0], [2, 0, 0, 0], [2, 0, 1, 0]],
    c=[[0, 0, 0, 0], [4, 0, 0, 0], [1, -1, 0, 0], [1, -1, -8 / 3, 0]],
    alpha=[0, 0, 1, 1],
    gamma_i=[0.5, 1.5, 0, 0],
    m=[2, 0, 1, 1],
    e=[0, 0, 0, 1],
    order=3,
)

_ROS3P_GAMMA = 0.5 + np.sqrt(3.0) / 6.0
_ROS3P = RosenbrockTableau(
    gamma=_ROS3P_GAMMA,
    a=[[0, 0, 0], [1.267949192431123, 0, 0], [1.267949192431123, 0, 0]],
    c=[[0, 0, 0], [-1.607695154586736, 0, 0], [-3.464101615137755, -1.732050807568877, 0]],
    alpha=[0, 1, 1],
    gamma_i=[_ROS3P_GAMMA, -0.2113248654051871, -1.077350269189626],
    m=[2, 0.5773502691896258, 0.4226497308103742],
    e=np.array([2, 0.5773502691896258, 0.4226497308103742]) - np.array([2.113248654051871, 1.0, 0.4226497308103742]),
    order=3,
)


class _AbstractRosenbrock(diffrax.AbstractAdaptiveSolver):
    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k
    tableau: ClassVar[RosenbrockTableau]

    def order(self, terms):
        return self.tableau.order

    def error_order(self, terms):
        # The embedded solution has order p - 1, so the local error estimate is O(h^p).
        return self.tableau.order

    def init(self, terms, t0, t1, y0, args):
        if not (isinstance(y0, jax.Array) or isinstance(y0, np.ndarray)) or jnp.ndim(y0) != 1:
            raise ValueError("wecjax's Rosenbrock solvers need the state as one flat array")
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        tab = self.tableau
        h = t1 - t0
        dtype = y0.dtype

        def f(t, y):
            return terms.vf(t, y, args)

        # One forward-mode pass gives J = df/dy and df/dt.
        f0, (dfdt, jac) = value_and_jacobians(f, t0, y0)
        n = y0.shape[0]
        w = jnp.eye(n, dtype=dtype) / (h * tab.gamma) - jac
        lu = jsl.lu_factor(w)
        us = []
        for i in range(tab.stages):
            y_i = y0 + sum((tab.a[i, j] * us[j] for j in range(i) if tab.a[i, j] != 0), jnp.zeros_like(y0))
            if i == 0:
                f_i = f0
            elif tab.alpha[i] == 0 and not np.any(tab.a[i, :i]):
                f_i = f0
            else:
                f_i = f(t0 + tab.alpha[i] * h, y_i)
            rhs = f_i + sum(((tab.c[i, j] / h) * us[j] for j in range(i) if tab.c[i, j] != 0), jnp.zeros_like(y0))
            if tab.gamma_i[i] != 0:
                rhs = rhs + (h * tab.gamma_i[i]) * dfdt
            us.append(jsl.lu_solve(lu, rhs))
        y1 = y0 + sum(tab.m[i] * us[i] for i in range(tab.stages) if tab.m[i] != 0)
        err = sum(tab.e[i] * us[i] for i in range(tab.stages) if tab.e[i] != 0)
        f1 = f(t1, y1)
        dense = dict(y0=y0, y1=y1, k=jnp.stack([f0 * h, f1 * h]))
        return y1, err, dense, None, diffrax.RESULTS.successful


def value_and_jacobians(f, t, y, time_derivative: bool = True):
    """f(t, y), df/dt and df/dy by one vmapped jvp over n + 1 tangents; with
    ``time_derivative=False`` over the n state tangents alone, and zeros for df/dt."""
    n = y.shape[0]
    if not time_derivative:
        f0, cols = jax.vmap(lambda dy: jax.jvp(lambda yy: f(t, yy), (y,), (dy,)), out_axes=(None, 0))(jnp.eye(n, dtype=y.dtype))
        return f0, (jnp.zeros_like(f0), cols.T)
    tangents_y = jnp.concatenate([jnp.zeros((1, n), y.dtype), jnp.eye(n, dtype=y.dtype)])
    tangents_t = jnp.concatenate([jnp.ones((1,), y.dtype), jnp.zeros((n,), y.dtype)])
    f0, cols = jax.vmap(lambda dt, dy: jax.jvp(f, (t, y), (dt.astype(jnp.result_type(t, y)), dy)), out_axes=(None, 0))(tangents_t, tangents_y)
    return f0, (cols[0], cols[1:].T)


class Rodas3(_AbstractRosenbrock):
    """Rodas3 (Sandu et al. 1997): 4 stages, order 3, L-stable, stiffly accurate; error estimate
    from an embedded order-2 solution (e = (0, 0, 0, 1))."""

    tableau: ClassVar[RosenbrockTableau] = _RODAS3


class Ros3p(_AbstractRosenbrock):
    """ROS3P (Lang & Verwer 2001): 3 stages, order 3, A-stable; embedded order 2."""

    tableau: ClassVar[RosenbrockTableau] = _ROS3P


class IteratingChord(diffrax.VeryChord):
    """diffrax's ``VeryChord`` (the chord method, with the Jacobian of the step's start) with the
    stopping rule of diffrax's pull request 754: from the second iteration on it stops where the
    iterate has converged by ``VeryChord``'s own test (the estimated remaining error under
    ``kappa``, default 0.01, of the tolerance) or the update is at rounding level, reports a
    divergence where the contraction rate exceeds 2 (or is not finite), and otherwise iterates
    on, up to the solver's ``root_find_max_steps`` (diffrax's Kvaerno3: 10; :func:`kvaerno3`: 3).

    diffrax 0.7.2's ``VeryChord`` reports a divergence at the
    second iteration whenever the iterate has not converged by then, so a stage that a third
    iteration would have converged fails and the whole step is rejected and retried smaller.
    Only the stopping rule differs, so a stage that 0.7.2 converges in two iterations is the
    same here, to the last digit. ``experiments/verychord_two_iterations.py`` measures the steps
    of the two; ``tests/test_solvers.py`` checks the rule case by case.
    """

    def terminate(self, fn, y, args, options, state, tags):
        # VeryChord's own tests (its thresholds, its linear-solve failure) decide where to stop
        # and how. Where it does not stop it still reports a divergence from the second
        # iteration on (diffrax 0.7.2), which makes optimistix end the solve; going on there is
        # the whole change.
        stop, result = super().terminate(fn, y, args, options, state, tags)
        return stop, optx.RESULTS.where(stop, result, optx.RESULTS.successful)


class GaussJordan(lx.AbstractLinearSolver):
    """A lineax solver for small dense square systems: the matrix's inverse by Gauss-Jordan
    elimination without pivoting (:func:`wecjax.fused.linalg.inverse`, the fused solver's), then
    each solve a mat-vec. For ``linear_solver=`` of diffrax's root finders
    (``diffrax.VeryChord(linear_solver=GaussJordan())``): under ``vmap`` it is element-wise
    arithmetic over the realizations where LU is a LAPACK call per realization. No pivoting is
    safe for the Newton matrix I - h gamma J when h is small enough; a zero pivot gives a
    non-finite solution, which the stage solve reports as a failure, so the step is retried
    smaller. The unknowns must be one flat array (wecjax's scaled state vector). Costs about n^3
    multiply-adds for the inverse and n^2 per solve (n = 13: the WEC)."""

    def init(self, operator, options):
        del options
        flat = [jax.tree_util.tree_leaves(operator.in_structure()), jax.tree_util.tree_leaves(operator.out_structure())]
        if operator.in_size() != operator.out_size() or any(len(leaves) != 1 or len(leaves[0].shape) != 1 for leaves in flat):
            raise ValueError("GaussJordan needs a square operator on one flat array (as wecjax's scaled state vector is)")
        from .fused.linalg import inverse

        # The transpose flag is static (a Python bool inside a pytree-opaque wrapper), as LU's.
        return inverse(operator.as_matrix()[:, :, None])[:, :, 0], eqxi.Static(False)

    def compute(self, state, vector, options):
        del options
        inv, transposed = state
        return (inv.T if transposed.value else inv) @ vector, lx.RESULTS.successful, {}

    def transpose(self, state, options):
        inv, transposed = state
        return (inv, eqxi.Static(not transposed.value)), {}

    def conj(self, state, options):
        inv, transposed = state
        return (inv.conj(), transposed), {}

    def assume_full_rank(self):
        return True


def kvaerno3(root_find_max_steps: int = 3) -> diffrax.Kvaerno3:
    """diffrax's ``Kvaerno3`` with :class:`IteratingChord` as its stage solves' root finder (its
    tolerances taken from the step-size controller, as for diffrax's default root finder), for
    ``solver=`` of :func:`wecjax.simulate` and the diffrax ensemble statistics.

    ``root_find_max_steps``: chord iterations a stage solve may take before its step is
    rejected (diffrax's Kvaerno3 allows 10, but 0.7.2's rule stops every stage at 2). With 3 it
    takes fewer steps and is faster for one solve at a time, and about as fast for vmapped
    realizations, where a stage solve iterates until every member has stopped; with 10 vmapped
    solves get slower (the decision record has the measurements). Not :func:`wecjax.simulate`'s
    default (yet): changing it moves every diffrax-path result within its tolerance.
    """
    if not (isinstance(root_find_max_steps, int) and root_find_max_steps >= 2):
        raise ValueError(f"root_find_max_steps must be an integer >= 2 (the chord decides from its second iteration on), got {root_find_max_steps!r}")
    return diffrax.Kvaerno3(root_finder=diffrax.with_stepsize_controller_tols(IteratingChord)(), root_find_max_steps=root_find_max_steps)


def kvaerno3_gauss_jordan() -> diffrax.Kvaerno3:
    """diffrax's ``Kvaerno3`` as :func:`wecjax.simulate` uses it by default, but with its stage
    solves' linear solves done by :class:`GaussJordan` instead of lineax's LU: the same steps,
    and faster for vmapped realizations (the performance page has the measurement). For
    ``solver=`` of :func:`wecjax.simulate` and the diffrax ensemble statistics."""
    return diffrax.Kvaerno3(root_finder=diffrax.with_stepsize_controller_tols(diffrax.VeryChord)(linear_solver=GaussJordan()))
