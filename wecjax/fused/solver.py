"""What the fused solver is asked to do: :class:`FusedSolver` and its strategy objects.

A :class:`FusedSolver` is a small tree of settings, each part one decision: the method (the
tableau), how the implicit stages are solved (:class:`Newton`, with a :class:`Valves` strategy
for switching laws such as check valves), how the step size is controlled
(:class:`StepController`), whether iteration matrices are kept across steps
(:class:`MatrixReuse`), how the solve is differentiated (:class:`Forward` or :class:`Reverse`)
and how an ensemble is cut into solves and lane groups (:class:`Batching`). Combinations that
cannot work are refused when the object is built. The configurations in use are named presets in
:mod:`wecjax.fused.presets`. Every field is static: a solver is a compile-time constant.
"""

from __future__ import annotations

import equinox as eqx

from .tableaus import ESDIRK, ROSENBROCK, order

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
]


def _positive_int(name: str, value, least: int = 1):
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= least):
        raise ValueError(f"{name} must be an int >= {least}, got {value!r}")


class Valves(eqx.Module):
    """How the Newton iteration treats a model's switching laws (its ``low_rank`` structure:
    laws whose slopes jump, as a check valve's when it opens). Every strategy corrects the
    iteration matrix at each iterate for the slopes there (Sherman-Morrison on the rank-m term),
    so a valve that opens inside a step does not make the iteration fail.

    ``check_samples``: a step across a switch (a valve opens or shuts between its ends) is
    accepted only if its cubic Hermite interpolant also matches its interior stage to the
    tolerance. The error estimate controls a step's end, not its samples, and a valve opening
    bends dP/dt at once; the wear statistics read the pressure at level crossings, which come
    with valve switches, so steps long enough to cross openings need the check.
    """

    check_samples: eqx.AbstractVar[bool]


class TangentValves(Valves):
    """Each iteration follows the laws' tangents at its iterate: the default."""

    check_samples: bool = eqx.field(static=True, default=False)


class CutValves(Valves):
    """As :class:`TangentValves`, but an iteration that would take a law across its kink (a
    valve's pressure drop through zero) is cut short at the kink, once per law and stage. It stops
    the iteration cycling across a concave law's kink, which pays at loose tolerances, for a model
    without a balance (:class:`BalancedValves` is better where there is one)."""

    check_samples: bool = eqx.field(static=True, default=True)


class BalancedValves(Valves):
    """Each iteration takes the laws' flows at their balance with the rest of the linearised
    stage equation (the model's ``low_rank.balance``, for a check valve
    :func:`wecjax.pto.valve_balance`) instead of along their tangents, and nothing is cut. From a
    shut valve the concave law's tangent throws the iterate far into the open side and back; the
    balance lands it where the valve's flow matches the pressure change that flow makes. For a
    model without a balance it is :class:`TangentValves` (with its ``check_samples``)."""

    check_samples: bool = eqx.field(static=True, default=True)


class Newton(eqx.Module):
    """The simplified-Newton iteration of the implicit (Kvaerno) stages.

    Attributes:
        iterations: at most this many per stage (the first 2 always run, unrolled; the rest only
            while a lane has not converged); a lane that has not converged rejects its step.
        tolerance: diffrax's VeryChord test, rate / (1 - rate) |dz| < tolerance in the max norm
            scaled by atol + rtol |y0|.
        sensitivity_iterations: iterations of the stage equation linearised at the converged
            stage that give its tangent (forward mode) or cotangent (their transpose, reverse
            mode), as CVODES's staggered corrector; at least 2 (1 lets the tangents blow up).
        valves: the :class:`Valves` strategy for a model's switching laws, or None to ignore
            them (a fixed matrix from the step's start: cheaper iterations, more rejected steps).
    """

    iterations: int = eqx.field(static=True, default=3)
    tolerance: float = eqx.field(static=True, default=0.01)
    sensitivity_iterations: int = eqx.field(static=True, default=2)
    valves: Valves | None = eqx.field(static=True, default=TangentValves())

    def __check_init__(self):
        # The convergence test needs a contraction rate, so the second iteration is the first that can pass it.
        _positive_int("Newton.iterations", self.iterations, 2)
        _positive_int("Newton.sensitivity_iterations", self.sensitivity_iterations, 2)
        if not self.tolerance > 0:
            raise ValueError(f"Newton.tolerance must be positive, got {self.tolerance!r}")
        if self.valves is not None and not isinstance(self.valves, Valves):
            raise ValueError(f"Newton.valves must be a Valves strategy or None, got {self.valves!r}")


class StepController(eqx.Module):
    """Step-size control: diffrax's PID controller (the coefficients pcoeff and icoeff come with
    the call, as the tolerances do) on the RMS norm of err / (atol + rtol max(|y0|, |y1|)).

    Attributes:
        safety, factor_min, factor_max: as diffrax's ``PIDController`` (factor_min applies to a
            rejected step).
        factor_min_accepted: the smallest factor from an accepted step to the next (diffrax: 1).
        first_step: the initial step [s] when none is carried in.
        filter_error: control with the error estimate filtered by the step's iteration matrix,
            (I - h gamma J)^-1 e, as RADAU5 does (Hairer and Wanner, Solving ODEs II, IV.8):
            Kvaerno's embedded methods are not L-stable, so without it a stiff component the step
            damps correctly still counts in the estimate at its size. It buys longer steps at
            loose tolerances, for a solution less smooth in the parameters.
        state_tolerance_factors: pairs (state index, factor): those scaled states' rtol and atol
            are multiplied by the factor in the error norm, the samples check and the Newton test
            (a per-state tolerance, as CVODES's vector atol).
    """

    safety: float = eqx.field(static=True, default=0.9)
    factor_min: float = eqx.field(static=True, default=0.2)
    factor_max: float = eqx.field(static=True, default=10.0)
    factor_min_accepted: float = eqx.field(static=True, default=1.0)
    first_step: float = eqx.field(static=True, default=1e-4)
    filter_error: bool = eqx.field(static=True, default=False)
    state_tolerance_factors: tuple = eqx.field(static=True, default=())

    def __check_init__(self):
        if not 0 < self.factor_min < 1 < self.factor_max:
            raise ValueError("StepController needs 0 < factor_min < 1 < factor_max")
        if not self.factor_min <= self.factor_min_accepted <= 1:
            raise ValueError("StepController needs factor_min <= factor_min_accepted <= 1")
        if not self.first_step > 0:
            raise ValueError(f"StepController.first_step must be positive [s], got {self.first_step!r}")
        factors = self.state_tolerance_factors
        pair_ok = lambda p: (  # noqa: E731
            isinstance(p, tuple)
            and len(p) == 2
            and isinstance(p[0], int)
            and not isinstance(p[0], bool)
            and p[0] >= 0
            and isinstance(p[1], (int, float))
            and p[1] > 0
        )
        if not (isinstance(factors, tuple) and all(pair_ok(p) for p in factors)):
            raise ValueError(f"state_tolerance_factors must be a tuple of (state index >= 0, factor > 0) pairs, got {factors!r}")
        if len({i for i, _ in factors}) != len(factors):
            raise ValueError(f"state_tolerance_factors names a state twice: {factors!r}")


class MatrixReuse(eqx.Module):
    """Keep a step attempt's iteration matrix M = (I - h gamma J)^-1 for later attempts while
    every running lane of the batch has h gamma within [1/factor, factor] of the h gamma M was
    formed with, has kept it fewer than ``steps`` attempts and did not fail its last iteration;
    otherwise every lane forms a fresh one (the lanes step in lockstep, so skipping the inverse
    saves time only where all skip it). A reused M changes how the iteration converges, not what
    it converges to; but stage tangents are iterated with M, so such a solve cannot be
    differentiated."""

    factor: float = eqx.field(static=True, default=1.5)
    steps: int = eqx.field(static=True, default=32)

    def __check_init__(self):
        if not (isinstance(self.factor, (int, float)) and self.factor > 1):
            raise ValueError(f"MatrixReuse.factor must be a number > 1, got {self.factor!r}")
        _positive_int("MatrixReuse.steps", self.steps)


class Forward(eqx.Module):
    """Differentiate in forward mode (``jax.jvp``, ``jax.jacfwd``) through the loop: a tangent
    costs a fraction of the solve and nothing is stored per step. No reverse mode."""


class Reverse(eqx.Module):
    """Differentiate in reverse mode (``jax.grad``, ``jax.vjp``) by a discrete adjoint over the
    recorded accepted steps (:mod:`wecjax.fused.adjoint`): one backward pass whatever the number
    of parameters, for a record per lane of ``record_per_sample`` steps per sample interval plus
    ``record_extra`` (the start-up from the first step size and short solves; 332 bytes a step
    for the 13-state model with Kvaerno3). A lane that takes more steps than its record holds
    makes the gradient NaN. No forward mode."""

    record_per_sample: float = eqx.field(static=True, default=4.0)
    record_extra: int = eqx.field(static=True, default=4096)

    def __check_init__(self):
        if not self.record_per_sample > 0:
            raise ValueError(f"Reverse.record_per_sample must be positive, got {self.record_per_sample!r}")
        if not (isinstance(self.record_extra, int) and self.record_extra >= 0):
            raise ValueError(f"Reverse.record_extra must be a non-negative integer, got {self.record_extra!r}")


class Batching(eqx.Module):
    """How an ensemble's streaming statistics (:func:`wecjax.montecarlo.ensemble_statistics`) are
    cut into fused solves.

    Attributes:
        solve_length: one batched solve spans the longest whole number of streaming chunks that
            is at most this long [s]; the lanes wait for the slowest only at a solve's end, and
            the sample buffer holds a solve's samples (3.1 MB a lane for 300 s of the 13-state
            model, times the tangents under forward mode).
        max_lanes: integrate the ensemble in groups of at most this many lanes, one group after
            another (None: all lanes in one batch). Small groups stay in the L1 cache when the
            loop runs as one kernel (:func:`wecjax.fused.request_loop_kernels`).
        steps_per_write: step attempts per inner loop, whose samples are written to the sample
            buffer by one scatter (0: a scatter after every attempt, one loop). An inner loop
            without a scatter can be compiled by XLA's CPU backend as one kernel.
    """

    solve_length: float = eqx.field(static=True, default=300.0)
    max_lanes: int | None = eqx.field(static=True, default=8)
    steps_per_write: int = eqx.field(static=True, default=32)

    def __check_init__(self):
        if not self.solve_length > 0:
            raise ValueError(f"Batching.solve_length must be positive [s], got {self.solve_length!r}")
        if self.max_lanes is not None:
            _positive_int("Batching.max_lanes", self.max_lanes)
        _positive_int("Batching.steps_per_write", self.steps_per_write, 0)

    def chunks_per_solve(self, n_chunks: int, chunk: float) -> int:
        """How many of ``n_chunks`` streaming chunks of ``chunk`` seconds one batched solve spans:
        the largest divisor of ``n_chunks`` whose span is at most ``solve_length`` (at least 1)."""
        fits = [k for k in range(1, n_chunks + 1) if n_chunks % k == 0 and k * chunk <= self.solve_length * (1 + 1e-12)]
        return max(fits, default=1)

    def groups(self, batch: int) -> tuple[int, int]:
        """How an ensemble of ``batch`` realizations is grouped: (number of groups, lanes per
        group), the groups as equal as they can be and at most ``max_lanes`` lanes each (one
        group of ``batch`` without a limit); the last group is filled by repeating its last
        realization."""
        if self.max_lanes is None or batch <= self.max_lanes:
            return 1, batch
        groups = -(-batch // self.max_lanes)
        return groups, -(-batch // groups)


class FusedSolver(eqx.Module):
    """The fused ensemble integrator's settings (all static): a whole ensemble advances in one
    XLA while loop, each lane with its own time, step size and controller state
    (:func:`wecjax.fused.integrate_batch`).

    The default is what ``wecjax run`` runs for the compressible model: Kvaerno4, valve-aware
    Newton, groups of 8 lanes. Other configurations in use are presets
    (:mod:`wecjax.fused.presets`).

    Attributes:
        method: "kvaerno4" (ESDIRK, L-stable, order 4 with an order-3 estimate), "kvaerno3"
            (order 3, for the incompressible model, whose stick band Kvaerno4's steps cannot
            cross) or a Rosenbrock method "rodas3" / "ros3p" (no iterations, but a lane can get
            trapped at a valve kink; the ``newton`` settings do not apply to them, and they take no matrix reuse).
        newton: the implicit stages' :class:`Newton` iteration.
        controller: the :class:`StepController`.
        matrix_reuse: a :class:`MatrixReuse`, or None (a fresh iteration matrix every attempt).
        differentiation: :class:`Forward` or :class:`Reverse`.
        batching: the :class:`Batching` of an ensemble into solves and lane groups.
        linear_block: use the model's linear block (the compressible model's radiation states):
            a forward-mode Jacobian pass without its tangents, and a block inverse.
        model_jacobian: use the model's hand-formed Jacobian where it has one.
        max_samples_per_step: a step holds at most this many sample times (which caps it).
        max_steps: step attempts per call (all lanes together) before the call gives up.
    """

    method: str = eqx.field(static=True, default="kvaerno4")
    newton: Newton = eqx.field(static=True, default=Newton())
    controller: StepController = eqx.field(static=True, default=StepController())
    matrix_reuse: MatrixReuse | None = eqx.field(static=True, default=None)
    differentiation: Forward | Reverse = eqx.field(static=True, default=Forward())
    batching: Batching = eqx.field(static=True, default=Batching())
    linear_block: bool = eqx.field(static=True, default=True)
    model_jacobian: bool = eqx.field(static=True, default=True)
    max_samples_per_step: int = eqx.field(static=True, default=8)
    max_steps: int = eqx.field(static=True, default=100_000)

    def __check_init__(self):
        if self.method not in (*ROSENBROCK, *ESDIRK):
            raise ValueError(f"method must be one of {sorted(ESDIRK)} or {sorted(ROSENBROCK)}, got {self.method!r}")
        for name, kind in [("newton", Newton), ("controller", StepController), ("batching", Batching), ("differentiation", (Forward, Reverse))]:
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"FusedSolver.{name} must be a {getattr(kind, '__name__', 'Forward or Reverse')}, got {getattr(self, name)!r}")
        if self.matrix_reuse is not None:
            if not isinstance(self.matrix_reuse, MatrixReuse):
                raise ValueError(f"FusedSolver.matrix_reuse must be a MatrixReuse or None, got {self.matrix_reuse!r}")
            if not self.uses_newton:
                raise ValueError(f"matrix_reuse needs a Kvaerno method (an iteration matrix), got {self.method!r}")
            if self.reverse:
                raise ValueError("matrix_reuse is for solves that are not differentiated; it cannot go with Reverse()")
        if self.max_samples_per_step < 2:
            raise ValueError("max_samples_per_step must be at least 2")
        _positive_int("max_steps", self.max_steps)

    @property
    def uses_newton(self) -> bool:
        """Whether the method has implicit stages solved by Newton iterations (the ESDIRKs)."""
        return self.method in ESDIRK

    @property
    def reverse(self) -> bool:
        """Whether the solve is differentiated in reverse mode."""
        return isinstance(self.differentiation, Reverse)

    @property
    def order(self) -> int:
        return order(self.method)
