"""Reverse mode through an adaptive diffrax solve that differentiates the steps the solve took.

Why this exists. diffrax's ``RecursiveCheckpointAdjoint`` keeps a few checkpoints of the loop
state and, in the backward pass, re-runs the forward steps between them. That re-run is another
compiled program, so it can round differently; on this stiff, kinked system a last-digit
difference can flip an adaptive decision (accept or reject, a Newton failure), and the backward
pass then differentiates a step sequence the forward pass never took. On
``tests/test_simulate.py``'s 4 s objective the bulk-modulus gradient came out -7.6e-11 at
rtol = 1e-9, against -2.90e-11 from forward mode and from converged central differences; with
16, 64, 256, 1024 or 4096 checkpoints it was -9.1e-11, -2.900e-11, -3.14e-11, -5.3e-11 and
-2.9015e-11 (the solve takes 8546 step attempts); at rtol = 1e-7, with 16 checkpoints, -1.03e-11
against -2.895e-11; and over 60 s at rtol = 1e-7 it was 2.5 % off the central difference, where
the gradient with every step checkpointed (nothing recomputed) was within 0.01 %
(``experiments/gradient_bulk_modulus.py``).

What :class:`ReplayAdjoint` does instead. The forward pass runs the adaptive solve as usual and
records its accepted steps: their end times, and the (scaled) state at the start of each. The
backward pass solves again along exactly those steps, with a controller that accepts every step
(:class:`ReplayController`), each step starting from the recorded state as its value
(:class:`ReplaySolver`), and differentiates that solve with ``RecursiveCheckpointAdjoint``. The
replay has no decisions left to flip and cannot drift from the recorded trajectory, so its
recomputations agree with each other and with the forward pass. diffrax's PID controller stops
gradients through its step-size factor, so the step times carry no derivative, and the replayed
gradient is the discrete derivative of the adaptive solve: the one that forward mode
(``diffrax.ForwardMode``) and reverse mode with every step checkpointed compute, to every digit
on the test objective.

Why the states and not only the times. A first version replayed the recorded step times from
the initial state alone. Under ``vmap`` in the streaming statistics (2 realizations x 100 s) the
replayed trajectory of one realization drifted by rounding from the recorded one, a valve opened
a few ulps later, and the recorded microsecond steps around the opening no longer converged
(the replay failed at t = 96.29 s, step 5379 of 5829, and the gradient was NaN). Newton's method
with a fresh Jacobian at every iteration (``optimistix.Newton``) in the replay failed on every
realization. Starting each step from the recorded state removes the drift.

Cost: one extra forward solve (the replay's) per gradient, and the record: ``max_steps`` step
times and states per solve (``max_steps`` x 14 float64 values for the 13-state model). Without
differentiation nothing changes: the plain solve runs, and records nothing. If a replayed step's
implicit solve fails, the gradient is NaN or the backward pass stops with lineax's error on a
non-finite input to the implicit stage's linear solve: never silently wrong.

Why the replay's stage solves stop on their own rule. diffrax's ``VeryChord`` decides after its
second iteration: it accepts the iterate only if its estimated error, ``d rate / (1 - rate)`` in
units of the tolerance (d the scaled size of the last update), is under ``kappa = 0.01``, and
otherwise reports a divergence, on which the forward pass rejects the step (diffrax 0.7.2;
diffrax's pull request 754, merged after that release, is described as iterating on where the
iteration has not converged; a rate above 2, which a cycling update trips, is still a divergence
in the code it changes). An accepted step passed that test, but the replay is another compiled
program, and a rounding-level difference can put the same iteration on the other side of it. On
``tests/test_simulate.py``'s 4 s solve at rtol = 1e-9, the recorded states perturbed by 1e-15
... 1e-11 (relative, random signs; four draws each) made 14 of 20 replays fail, most near t =
0.72 s, where at one step the updates cycled between 0.04 and 0.13 of the tolerance (a valve
law's kink) and never met ``kappa``; and with XLA's backend at optimisation level 0 the
unperturbed test gradient was NaN. So the replay's stage solve (:class:`ReplayChord`) accepts,
from the second iteration on, what ``VeryChord`` accepts (the same iterations, so the same
gradient wherever the forward pass converged cleanly) and also an iterate whose last update was
under the tolerance; it fails only on a non-finite iterate or after diffrax's
``root_find_max_steps`` iterations. All 20 perturbed replays then finished. At the default build
and tolerance (1e-6) it happened too: the design objective's diffrax gradient over 8
realizations x 200 s stopped with lineax's error in one of eight batches (keys 100 ... 107)
before this rule, and finished every batch after it (``experiments/replay_design_gradient.py``).
Around :class:`wecjax.solvers.IteratingChord` (``solver=wecjax.solvers.kvaerno3()``), which
iterates on where 0.7.2's ``VeryChord`` fails, the replay iterates on as it does, and accepts an
update under the tolerance only where that chord would report a divergence.

A solve that failed in the forward pass (its step budget, the cylinder end) is replayed up to
where it stopped and keeps a finite gradient, so that an ensemble that leaves it out (a zero
cotangent) keeps a finite one too.
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

__all__ = ["ReplayAdjoint", "ReplaySolver", "ReplayChord", "ReplayController", "replay_solver"]


class ReplayAdjoint(eqx.Module):
    """Reverse mode that replays the forward pass's accepted steps (the default of ``simulate``).

    Arguments:
        checkpoints: checkpoints of the replayed solve for diffrax's ``RecursiveCheckpointAdjoint``
            (default: diffrax's choice). More cost memory and save recomputation; the gradient is
            the same whatever the number, which is the point of replaying.
    """

    checkpoints: int | None = eqx.field(static=True, default=None)


class ReplaySolver(diffrax.AbstractWrappedSolver):
    """``solver``, each of whose steps starts from the recorded state ``states[k]`` (the forward
    pass's, at the start of its k-th accepted step) as its value, and from the replayed state
    for its derivatives: ``y = states[k] + (y - stop_gradient(y))``. So the replay cannot drift
    from the forward pass's trajectory (a drift of a few ulps moves a valve opening, and the
    recorded microsecond steps there then no longer converge), and its derivatives are those
    of the chain of steps, as with every step checkpointed."""

    solver: diffrax.AbstractSolver
    states: jax.Array

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def interpolation_cls(self):  # pyright: ignore
        return self.solver.interpolation_cls

    @property
    def root_finder(self):  # diffrax fills its tolerances from the controller's, as for `solver`
        return self.solver.root_finder

    def order(self, terms):
        return self.solver.order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def init(self, terms, t0, t1, y0, args):
        return self.solver.init(terms, t0, t1, y0, args), jnp.asarray(0)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        inner, index = solver_state
        y0 = self.states[index] + (y0 - jax.lax.stop_gradient(y0))
        y1, y_error, dense_info, inner, result = self.solver.step(terms, t0, t1, y0, args, inner, made_jump)
        return y1, y_error, dense_info, (inner, index + 1), result

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)


class ReplayChord(optx.AbstractRootFinder):
    """The root finder of a replayed step's stage solves (:func:`replay_solver` puts it in the
    solver): the forward pass's ``diffrax.VeryChord`` (or a subclass, such as
    :class:`wecjax.solvers.IteratingChord`) with a rule for the replay of an accepted step (the
    module docstring, "Why the replay's stage solves stop on their own rule"): from the second
    iteration on, stop where the chord stops successfully, and where it would stop with a
    failure (diffrax 0.7.2's ``VeryChord``: every second iteration that has not converged;
    ``IteratingChord``: a contraction rate over 2) but the last update was smaller than the
    tolerance (its scaled size under 1); iterate on where the chord does, or where it would fail
    on a larger update; fail on a failed linear solve or a non-finite update, or after the
    solver's ``root_find_max_steps`` iterations."""

    chord: diffrax.VeryChord

    # The tolerances and norm are the chord's: diffrax fills them from the step-size controller.
    @property
    def rtol(self):
        return self.chord.rtol

    @property
    def atol(self):
        return self.chord.atol

    @property
    def norm(self):
        return self.chord.norm

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        return self.chord.init(fn, y, args, options, f_struct, aux_struct, tags)

    def step(self, fn, y, args, options, state, tags):
        return self.chord.step(fn, y, args, options, state, tags)

    def terminate(self, fn, y, args, options, state, tags):
        chord_stops, chord_result = self.chord.terminate(fn, y, args, options, state, tags)
        linear_failed = state.result != optx.RESULTS.successful
        at_least_two = state.step >= 2
        finite = jnp.isfinite(state.diffsize)
        chord_succeeds = chord_result == optx.RESULTS.successful
        # optimistix stops the iteration where terminate says so or its result is a failure
        chord_would_stop = chord_stops | ~chord_succeeds
        accept = chord_would_stop & (chord_succeeds | (state.diffsize < 1))
        stop = linear_failed | (at_least_two & (accept | ~finite))
        result = optx.RESULTS.where(
            linear_failed,
            state.result,
            optx.RESULTS.where(at_least_two & ~finite, optx.RESULTS.nonlinear_divergence, optx.RESULTS.successful),
        )
        return stop, result

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return self.chord.postprocess(fn, y, aux, args, options, state, tags, result)


def replay_solver(solver: diffrax.AbstractSolver, states: jax.Array) -> ReplaySolver:
    """``solver`` for the replay: a :class:`ReplaySolver` starting its steps from ``states``,
    whose stage solves (where ``solver`` uses diffrax's ``VeryChord``) stop by
    :class:`ReplayChord`'s rule."""
    if isinstance(getattr(solver, "root_finder", None), diffrax.VeryChord):
        solver = eqx.tree_at(lambda s: s.root_finder, solver, ReplayChord(solver.root_finder))
    return ReplaySolver(solver, states)


class ReplayController(diffrax.AbstractAdaptiveStepSizeController):
    """A diffrax step-size controller that steps along recorded accepted step ends ``step_ts``
    (padded with inf), accepting each step, and stops with a failure where the record ends before
    ``t_end``: the backward pass of :class:`ReplayAdjoint` solves with it. Public for replaying a
    recorded solve by hand; costs nothing beyond the steps.

    It is "adaptive" only so that diffrax gives the implicit solver's Newton iteration the same
    rtol, atol and norm as the forward pass's controller.
    """

    step_ts: jax.Array
    t_end: jax.Array
    rtol: float | jax.Array
    atol: float | jax.Array
    norm: Callable = eqx.field(static=True)

    def wrap(self, direction):
        return self

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        return self.step_ts[0], jnp.asarray(0)

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        index = controller_state + 1
        # diffrax's implicit Runge-Kutta solvers report a failed stage solve as an infinite error.
        converged = jnp.all(jnp.stack([jnp.all(jnp.isfinite(e)) for e in jax.tree_util.tree_leaves(y_error)]))
        # The record ends before the end time where the forward pass stopped early (a failure or
        # an event): stop there too, rather than take a step that was never taken.
        exhausted = ~jnp.isfinite(self.step_ts[index]) & (t1 < self.t_end)
        result = diffrax.RESULTS.where(
            converged,
            diffrax.RESULTS.where(exhausted, diffrax.RESULTS.max_steps_reached, diffrax.RESULTS.successful),
            diffrax.RESULTS.dt_min_reached,
        )
        return jnp.asarray(True), t1, self.step_ts[index], jnp.asarray(False), index, result


@eqx.filter_custom_vjp
def replayed_solve(diff, arrays, solve: Callable, controller, adjoint: ReplayAdjoint):
    """``solve(diff, arrays, controller, diffrax_adjoint, record, replay=None)`` with
    :class:`ReplayAdjoint`'s VJP.

    ``solve`` returns ``(out, recorded, ok)``: its outputs; when ``record``, the accepted steps as
    ``(step ends, states at their starts)``, padded with inf (else None); and whether it
    succeeded. ``replay``: recorded states to start each step from. ``diff`` holds what may be
    differentiated (parameters, excitation, initial state); ``arrays = (save times,)``, which
    may not be. ``controller`` is the forward pass's adaptive controller. Returns ``out``.
    """
    out, _, _ = solve(diff, arrays, controller, diffrax.RecursiveCheckpointAdjoint(), False)
    return out


@replayed_solve.def_fwd
def _replayed_solve_fwd(perturbed, diff, arrays, solve, controller, adjoint):
    out, recorded, ok = solve(diff, arrays, controller, diffrax.RecursiveCheckpointAdjoint(), True)
    return out, (recorded, ok)


@replayed_solve.def_bwd
def _replayed_solve_bwd(residuals, grad_out, perturbed, diff, arrays, solve, controller, adjoint):
    (step_ts, states), forward_ok = residuals
    replay = ReplayController(step_ts, arrays[0][-1], controller.rtol, controller.atol, controller.norm)

    def along_recorded_steps(d):
        out, _, ok = solve(d, arrays, replay, diffrax.RecursiveCheckpointAdjoint(adjoint.checkpoints), False, states)
        return out, ok

    (_, replay_ok), vjp = eqx.filter_vjp(along_recorded_steps, diff)
    (grad,) = vjp((grad_out, None))
    # NaN where the replay failed a solve the forward pass finished. A solve that failed in the
    # forward pass is replayed up to where it stopped: its gradient stays finite, so that an
    # ensemble that leaves failed realizations out (zero cotangents) keeps a finite gradient.
    ok = replay_ok | ~forward_ok
    grad = jax.tree_util.tree_map(lambda g, p: jnp.where(ok, g, jnp.nan) if p else None, grad, perturbed, is_leaf=lambda x: x is None)
    return grad
