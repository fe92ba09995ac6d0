"""A lane-batched stiff integrator for ensembles, fused into one XLA while loop.

Why this exists (benchmarks/README.md, ``profile_step.py``): vmapping a diffrax solve of the
13-state model spends most of a step in control flow (the nested Newton loops of the implicit
stages, masked lane by lane) and in LAPACK's LU, which XLA on CPU calls once per lane. Here a
whole ensemble advances in one ``lax.while_loop`` whose body is straight-line code over the
batch axis:

* every lane keeps its own time, step size and controller state; one loop iteration is one
  step *attempt* for every running lane (accepted or rejected per lane, finished lanes idle);
* a step is a Kvaerno ESDIRK step (Kvaerno3 by default, or Kvaerno4; the same tableaus as
  ``diffrax.Kvaerno3/4``) whose implicit stages take a fixed number of simplified-Newton
  iterations against one matrix inverse per step, as straight-line code; a lane whose
  iteration has not converged rejects its step. Or a Rosenbrock step
  (:class:`wecjax.solvers.RosenbrockTableau`, "rodas3"/"ros3p"): one Jacobian, one inverse
  and s mat-vecs, no iterations at all, but see the class for why it is not the default;
* with ``low_rank_jacobian`` (the compressible model's check valves, a rank-4 part of the
  Jacobian whose slopes jump as a valve opens), each Newton iteration corrects that matrix for
  the slopes at its iterate by Sherman-Morrison, so a valve opening within a step does not make
  the iteration fail;
* the Jacobian and df/dt come from one forward-mode pass (n + 1 tangents), or from a Jacobian
  formed by hand (``jacobian``, e.g. :meth:`wecjax.model.Compressible.jacobian`), at the start
  of a step, and that pass also gives the f(t1, y1) needed by the step's Hermite dense output,
  so an accepted step's end values are the next step's start values (first same as last);
* the matrix inverse is written in jnp with the batch axis last (no pivoting, see
  :func:`inverse`), so XLA vectorises it across lanes instead of calling LAPACK per lane,
  and each linear solve is a mat-vec;
* with ``linear_block`` (:class:`wecjax.model.LinearBlock`: the compressible model's six
  radiation states, linear with constant coefficients, driven by V and felt through dV/dt),
  the forward-mode pass carries tangents only along the other states (8 instead of 14 for
  the 13-state model), and the inverse is taken by the Schur complement of the block, whose
  coupling is then rank one (:func:`block_inverse`); a 32-lane step is ~15 % cheaper;
* the solution is written straight into a sample buffer on the uniform grid t0 + i dt by
  cubic Hermite interpolation, at most ``max_samples_per_step`` samples per step (the step
  size is capped so a step never holds more); the writes are one scatter per iteration, and
  no carried array of the sample buffer's size is ever selected lane by lane (which is what
  a ``jax.vmap`` of a per-lane while loop would do).

Step-size control is diffrax's PID controller (same formula, coefficients and clipping) on the
RMS norm of err / (atol + rtol max(|y0|, |y1|)), so a tolerance means what it means for
:func:`wecjax.simulate`.

Differentiation: forward mode (``jax.jvp``, ``jax.jacfwd``) works through the whole loop, in
the arguments, the initial states and anything ``rhs`` closes over. The step sizes and the
Newton/Rosenbrock matrices are held fixed (``stop_gradient``, as diffrax's step-size controller
does), so the tangent is the derivative of the discrete solution along its step sequence. An
implicit stage's tangent is not that of its Newton iterations: once the stage has converged,
``FusedSolver.sensitivity_iterations`` iterations of the stage equation linearised at the
converged stage give it (:func:`_staggered_newton`, CVODES's staggered corrector). No second
derivatives are formed, nothing is stored per step, and a tangent costs a fraction of the solve
(benchmarks/README.md).

Reverse mode (``jax.grad``, ``jax.vjp``) works with ``FusedSolver(differentiation="reverse")``,
by a discrete adjoint (``lax.while_loop`` itself has no transpose): the forward pass records the
start (t, h, next sample), implicit stages and end state of every accepted step of every lane;
the backward pass replays the accepted steps from the last to the first, each from its start (the
end of the step before) with the same h and Newton matrix, its stages taken from the record (the
last stage of these stiffly accurate methods is the recorded end), so with no Newton iterations,
and takes the VJP of (its end state, the samples it wrote), carrying the state's cotangent back
step by step and summing the cotangents of whatever the rhs closes over. An implicit stage's
cotangent is then the transpose of its staggered iterations (their J^T products by the
hand-formed Jacobian, where the solve has one), which JAX derives from
:func:`_staggered_newton`'s tangent rule, so the
gradient is the transpose of forward mode's tangent map along the same steps (tested equal to
rounding). It costs one backward pass whatever the number of parameters, and memory for the
record: per lane ``reverse_record_per_sample`` steps per sample plus 4096, 332 bytes each for the
13-state model with Kvaerno3 (41 MB per lane for a 300 s solve at the default; more accepted
steps than that make the gradient NaN, which
:func:`wecjax.design.optimise` refuses with a hint). Such a solver has no forward mode (a
``custom_vjp``); :mod:`wecjax.design` uses forward mode for the default ``"forward"``.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .solvers import RosenbrockTableau, _RODAS3, _ROS3P, _value_and_jacobians

__all__ = [
    "FusedSolver",
    "BatchedSolution",
    "inverse",
    "block_inverse",
    "matvec",
    "jacobian_pass",
    "integrate_batch",
    "request_loop_kernels",
    "loop_kernels_active",
]

_TABLEAUS = {"rodas3": _RODAS3, "ros3p": _ROS3P}

# Kvaerno's (2004) 3/2 and 4/3 ESDIRKs, diffrax's own tableaus, with the order of each: explicit
# first stage, one diagonal coefficient, stiffly accurate (the solution is the last stage), L-stable.
_ESDIRK = {"kvaerno3": (diffrax.Kvaerno3.tableau, 3), "kvaerno4": (diffrax.Kvaerno4.tableau, 4)}
for _tab, _ in _ESDIRK.values():
    assert np.allclose(_tab.a_diagonal[1:], _tab.a_diagonal[1]) and _tab.a_diagonal[0] == 0
    assert np.allclose(_tab.b_sol, [*_tab.a_lower[-1], _tab.a_diagonal[1]])

# XLA's CPU backend compiles a while loop as one kernel (SmallWhileLoopHoistingPass: the loop
# becomes a call emitted whole, without the thunk runtime's dispatch of each kernel) when the
# bytes its body and condition access are under this backend option, default 1024, and it holds
# no scatter, sort, custom call (LAPACK) or Eigen dot. It is read from XLA_FLAGS once, when the
# backend starts.
LOOP_KERNEL_OPTION = "xla_cpu_small_while_loop_byte_threshold"
# XLA's CPU backend hands some dots, element-wise and reduce subgraphs to the YNNPACK library as
# custom fusions, which the hoisting pass refuses. A fused step's mat-vecs under forward mode
# (a tangent per design parameter) become such fusions, so its loop ran kernel by kernel: the
# 4 x 300 s design gradient took 10.6 s with them against 2.9 s without (benchmarks/gradient.py).
# request_loop_kernels turns them off.
YNN_OFF = "--xla_cpu_experimental_ynn_fusion_type=-individual_dot,-dot,-eltwise,-reduce"


def request_loop_kernels(threshold: int = 1 << 30, environ=None) -> bool:
    """Ask XLA's CPU backend to compile every while loop that accesses fewer than ``threshold``
    bytes per iteration, and has no scatter, sort or custom call, as one kernel: the fused
    solver's inner loops (:attr:`FusedSolver.steps_per_write`) then run without the runtime's
    kernel-by-kernel dispatch (with ``steps_per_write=32``), 1.51x, 1.13x, 1.11x faster per
    lane-step pinned to one core at 8, 32, 64 lanes, and 3.26x, 2.06x, 1.66x unpinned
    (``benchmarks/loop_kernels.py``); under forward mode (the 4 x 300 s design gradient, 7
    tangents) 2.9 s against 7.8 s without (``benchmarks/gradient.py``). Such a loop runs on one
    thread, so a user's loop over large arrays that XLA would have split across threads can get
    slower, which is why the library does not ask on import; ``wecjax run`` and ``wecjax
    optimise`` do.

    It adds ``xla_cpu_small_while_loop_byte_threshold=<threshold>`` to the backend options of
    ``XLA_FLAGS`` in ``environ`` (default ``os.environ``, which processes started later, e.g.
    Dask workers, inherit): a ``--xla_backend_extra_options=`` of its own, or appended to the
    one ``XLA_FLAGS`` already has (whose threshold, if it sets one, is kept). It also turns off
    XLA's YNNPACK fusions (:data:`YNN_OFF`), which the hoisting refuses and which forward-mode
    tangents of the step's mat-vecs become (unless ``XLA_FLAGS`` already sets
    ``--xla_cpu_experimental_ynn_fusion_type``). It takes effect only in processes whose JAX
    backend has not started yet: call it before the first JAX computation; with the default
    ``environ`` and a backend already running it changes nothing and returns False. Otherwise
    it returns True. :func:`loop_kernels_active` says whether the running backend took it.
    """
    if not (isinstance(threshold, int) and threshold > 0):
        raise ValueError(f"threshold must be a positive number of bytes, got {threshold!r}")
    if environ is None:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():  # too late for this process's backend
            return False
        environ = os.environ
    words = environ.get("XLA_FLAGS", "").split()
    if not any(w.startswith("--xla_cpu_experimental_ynn_fusion_type") for w in words):
        words.append(YNN_OFF)
    option = f"{LOOP_KERNEL_OPTION}={threshold}"
    extra = "--xla_backend_extra_options="
    at = [i for i, w in enumerate(words) if w.startswith(extra)]
    if not at:
        words.append(extra + option)
    elif not any(LOOP_KERNEL_OPTION in words[i] for i in at):  # joins the last one, which XLA reads
        words[at[-1]] = f"{words[at[-1]]},{option}" if words[at[-1]] != extra else extra + option
    environ["XLA_FLAGS"] = " ".join(words)
    return True


def loop_kernels_active() -> bool:
    """Whether this process's CPU backend compiles loops as one kernel (:func:`request_loop_kernels`):
    compiles a scatter-free loop over 2048 floats (16 kB a pass, above XLA's default threshold)
    and looks for the hoisted call in the compiled program."""

    def loop(x):
        return jax.lax.while_loop(lambda c: c[1] < 3, lambda c: (jnp.sin(c[0]) * 1.5, c[1] + 1), (x, 0))[0]

    text = jax.jit(loop).lower(jax.ShapeDtypeStruct((2048,), jnp.float32)).compile().as_text()
    return "xla_cpu_small_call" in text


# Lane status codes (BatchedSolution.status).
_RUNNING, DONE, FAILED, EVENT = 0, 1, 2, 3


class FusedSolver(eqx.Module):
    """Settings of the fused ensemble integrator (all static).

    Attributes:
        method: "kvaerno3" (default; ESDIRK, L-stable, order 3 with an order-2 estimate, 3
            implicit stages), "kvaerno4" (order 4 with an order-3 estimate, 4 implicit stages),
            "rodas3" (Rosenbrock, L-stable, order 3) or "ros3p" (Rosenbrock, A-stable).
            On the compressible model Kvaerno4 costs about 1.3x Kvaerno3 per step and takes
            fewer steps: on the throughput case (4 x 1500 s against the 1e-9 reference) it is
            more accurate at every tolerance from 1e-5 down (4.6e-7 against 3.6e-6 at 1e-6) and
            1.1x, 1.4x, 1.8x as fast at 1e-5, 1e-6, 1e-7 (``benchmarks/work_precision.py``), so
            ``wecjax run`` uses it there (at looser tolerances, with ``cut_at_switches`` and
            ``filter_error``, Kvaerno3 is the faster: :func:`wecjax.study.fused_solver`). It is not the default because at the incompressible
            model's stick-band edge (|V| = 1e-3 m/s) dV/dt drops across the edge in the
            direction of motion (measured: 1.79 outside, 0.08 m/s^2 inside), so for steps that
            would cross it the implicit stage equations have no solution; Kvaerno4's steps then
            shrink geometrically without crossing (4 of 4 realizations x 600 s failed at 1e-7
            and 1 of 4 at 1e-6), where Kvaerno3 got through them all.
            Kvaerno5 was tried and is not offered: its wear-profile error stalls (7e-5 at 1e-6)
            and its samples miss a 1e-8 tolerance on a closed form by 2x, because the cubic
            Hermite samples cannot follow its long steps.
            The Rosenbrock methods cost about half as much per step, but on this model a
            lane now and then gets trapped at a valve kink: the linearised step crosses the
            kink, is rejected, and the step size collapses to ~1e-6 s for thousands of steps
            (measured: one lane of 64 took 30,000 steps in 50 s where the others took
            ~5,000), and the whole batch waits for it. The Kvaerno methods' Newton iterations
            see the kink and do not get trapped.
        newton_iterations, newton_tolerance: simplified-Newton iterations per implicit stage, at
            most (the first 3 always run, the rest only while a lane has not converged) and the
            convergence test (diffrax's VeryChord test: rate / (1 - rate) |dz| < tolerance in
            the max norm scaled by atol + rtol |y0|). With 3 iterations, all of them run
            unrolled: on 64 lanes x 50 s at 1e-5, 3 iterations gave 1755 realization-s per
            wall-s, 4 gave 1374; on the throughput case (2 x 1500 s against the 1e-9 reference),
            2 iterations lost accuracy at 1e-3 (wear-profile error 1.6e-2 against 6.9e-3 with
            3) and kept it at 1e-5 (2.8e-4 either way, 1.3x faster there): 3 is the default.
            With the valve-aware iteration and its cut at the valves' kinks (``cut_at_switches``)
            a few stages need more: the throughput benchmark and
            ``wecjax run`` (:func:`wecjax.study.fused_solver`) use up to 5 for the compressible
            model at tolerances looser than 2e-5 with loop kernels (64 x 1500 s at 1e-4 on 2
            processes: 13245 realization-s per wall-s and 43.6k steps per realization, against
            11817 and 60.3k with at most 3, and 11020 and 73.9k before the cut, 2026-12-18;
            ``benchmarks/throughput.py``). At 1e-6, and without loop kernels (whose absence
            makes the extra iterations' loop cost more than it saves: 32 lanes x 100 s at 1e-6 in
            one batch, 3.42 s against 2.16 s with 3, ``benchmarks/valve_newton.py``), 3.
        sensitivity_iterations: under forward mode, iterations of the linearised stage equation
            at each converged implicit stage that give the stage's tangent, with the Newton
            matrix, from the predictor's tangent (CVODES's staggered corrector); at least 2.
            The tangents do not go through the Newton iterations themselves: the primal
            iterations carry none, and the linearisation is at the converged stage rather than
            at each iterate. On the design gradient (4 x 300 s, against forward mode at 1e-9,
            ``benchmarks/gradient_sensitivity.py``) 2 iterations were as accurate as
            differentiating the 3 Newton iterations at 1e-6 (7.9e-4 against 7.3e-4 of the
            largest component) and 6x more accurate at 1e-7 (6.8e-5 against 4.2e-4), and
            cheaper; 3 gave the same accuracy as 2 at more cost, and 1 made the tangents
            blow up (NaN): what is left of a stage tangent's iteration is divided by h gamma in
            the stage slope k = (z - base) / (h gamma).
        safety, factor_min, factor_max: as diffrax's PIDController (factormin applies to a
            rejected step).
        factor_min_accepted: the smallest factor from an accepted step to the next (diffrax: 1,
            an accepted step never shrinks the next one).
        max_samples_per_step: a step holds at most this many sample times (caps the step at
            (max_samples_per_step - 1) sample intervals).
        max_steps: step attempts per call (all lanes together) before the call gives up.
        first_step: the initial step [s] when none is carried in.
        low_rank_newton: for a model with a ``low_rank_jacobian`` (the compressible model's
            check valves), correct the Newton matrix at every iteration for the valve slopes
            at the iterate (``integrate_batch``'s ``low_rank_jacobian``; Kvaerno methods only).
            A valve that opens within a step makes the pressure stiff at once (time constant
            1.3 us), and the Jacobian from the step's start, with the valve shut, then cannot
            converge unless h is ~1e-6 s; with the correction the step does not collapse.
            On 64 lanes x 50 s: 14-30 % fewer steps for the slowest lane, 1.2-1.6x faster
            (``benchmarks/valve_newton.py``); on 2 lanes 14-19 % fewer steps but no faster,
            and forward-mode gradients of small batches are 1.3-1.5x slower with it (each
            iteration costs more), so ``wecjax optimise`` turns it off. With ``cut_at_switches``
            a Newton step that would take a valve across its kink is also cut short at the kink
            (:func:`_newton`): without the cut, on 8 lanes x 100 s at 1e-4, 19 % of step
            attempts were rejected, 95 % of them because the iteration cycled between a valve's
            two sides; with it and up to 5 iterations, 42 % fewer step attempts (2918 against
            5000 per lane).
        linear_block: for a model with a ``linear_block`` (the compressible model's radiation
            states), form the Jacobian without their tangents and invert the Newton matrix by
            blocks (``integrate_batch``'s ``linear_block``); the same matrices up to rounding.
        solve_length: in the streaming statistics (:func:`wecjax.montecarlo.ensemble_statistics`),
            one batched solve spans the longest whole number of streaming chunks that is at most
            this long [s] (at least one chunk), and its samples are folded chunk by chunk. The
            lanes wait for the slowest one only at the end of a solve, so longer solves waste
            less: on 32 lanes x 500 s at 1e-5, 5 % more loop iterations than the mean lane's
            steps with 250 s solves against 17 % with 50 s solves; on 32 x 1500 s, 300 s solves
            were 1.11-1.26x as fast as 50 s ones (``benchmarks/solve_length.py``).
            The sample buffer holds a solve's samples: (solve length / sample_dt) x n states per
            lane (3.1 MB for 300 s of the 13-state model), times the tangents under forward mode.
        steps_per_write: step attempts per inner loop, whose samples are kept in a small buffer
            and then written to the sample buffer by one scatter (0, the default: a scatter
            after every attempt, one loop). The inner loop has no scatter, so XLA's CPU backend
            can compile it as one kernel when asked to (:func:`request_loop_kernels`), instead
            of running its few hundred small kernels one by one through the runtime's thread
            pool: ``wecjax run`` and ``wecjax optimise`` use 32 with that request (1.1-1.5x
            pinned, 1.7-3.3x unpinned, ``benchmarks/loop_kernels.py``; the forward-mode design
            gradient, 4 x 300 s, 2.9 s against 7.8 s with 0, ``benchmarks/gradient.py``).
            Without the request the two forms run at the same speed, but forward mode is slower
            grouped (12.9 s against 8.7 s for that gradient, 2026-12-16), so 0 is the default.
        max_lanes: in the streaming statistics, integrate an ensemble in groups of at most this
            many lanes, one group after another (None, the default: all lanes in one batch).
            With loop kernels a lane-step costs less in small groups (their arrays stay in the
            L1 cache, and fewer lanes wait for the slowest one at the end of each solve):
            ``wecjax run`` and ``wecjax optimise`` use 8 (``benchmarks/lanes.py``). Without them, the thread pool's
            hand-offs cost per kernel, so bigger batches are cheaper per lane.
        cut_at_switches: with ``low_rank_switches`` (the compressible model's valve pressure
            drops), cut a Newton step that would take a switch across zero short at the kink
            (:func:`_newton`), which stops the iteration cycling across a valve's kink. Off by
            default: it pays at loose tolerances, where steps are long enough to cross valve
            openings (1.2x on the throughput ensemble at 1e-4 with up to 5 iterations), not at
            1e-6 (8 lanes x 300 s: 0.657 s against 0.655 s without), and the samples inside a
            step that crosses an opening are interpolated across the bend in dP/dt
            (``check_samples_at_switches``, which should go with it). :func:`wecjax.study.fused_solver`
            turned both on, with up to 5 iterations, at tolerances looser than 2e-5, until the
            balance replaced the cut there (``balance_at_switches``, 2026-12-23).
        balance_at_switches: with ``low_rank_switches`` and a ``low_rank_balance`` (the
            compressible model's valves: :meth:`wecjax.model.Compressible.low_rank_balance`), each
            Newton iteration takes the switching laws' flows at their balance with the rest of
            the linearised stage equation instead of along their tangents (:func:`_balanced_update`),
            and no step is cut (it replaces ``cut_at_switches``, which stays the fallback for a
            model without a balance). A check valve's turbulent law is concave: its tangent from a
            shut or barely open valve throws the iterate far into the open side and back, and the
            cut lands it at the kink, from which it crawls to the stage over 2-3 more iterations
            while the other lanes wait (``benchmarks/README.md``, "2026-12-23, later"); the
            balance lands it where the valve's flow matches the pressure change that flow makes.
            On the throughput ensemble (64 x 1500 s against a 1e-8 solve, the loose settings
            otherwise): 42.3k steps a realization against 46.7k with the cuts at 2e-4, 50.8k
            against 56.5k at 1e-4, for the same wear error (median 3.1e-4 and 2.4e-4 against
            3.9e-4 and 2.4e-4; 3 and 0 realizations over 1 % against 2 and 1;
            ``benchmarks/README.md``, "2026-12-23, evening"). Off by default, as the cut is.
        check_samples_at_switches: with ``low_rank_switches``, a step in which a switch changes
            sign between the step's ends (a valve opens or shuts) is accepted only if its cubic
            Hermite interpolant also matches its interior stage (Kvaerno3's at 0.87 h,
            Kvaerno4's at 0.60 h) to the tolerance, in the same RMS norm as the error estimate.
            The error estimate controls the step's end, not its samples, and a valve opening
            bends dP/dt at once: with the Newton steps cut at the kinks, a step can cross an
            opening in one go, and the samples inside it are then interpolated across the bend.
            What it buys: the largest sample error of 32 lanes x 100 s at 1e-6 against a 1e-9
            solve, in the scaled states (MPa for the pressures), at a valve opening: 1.7e-2 with
            the cuts (2.1e-2 with up to 5 iterations), 1.1e-3 with this check, 8.4e-4 before
            the cuts (``benchmarks/valve_newton.py``). The wear statistics need it at loose
            tolerances: the bore profile sums the pressure at the level crossings, and the
            reversals that make them come with valve switches. On the throughput ensemble's 64
            realizations x 1500 s at 1e-4 against a 1e-8 solve, with the cuts, 5 iterations,
            the filter and Kvaerno3, the median wear-profile error was 6.0e-3 without it and
            4.1e-4 with it, 15 and 5 realizations more than 1 % off, for 14 % more steps
            (``benchmarks/records/ensemble_accuracy_samples_check_2026-12-22.json``; the 4 check
            realizations of ``benchmarks/work_precision.py`` had not shown it). Off by default,
            where the cuts and the balance are (which cross openings in one go alike):
            :func:`wecjax.study.fused_solver` turns it on with the balance.
        filter_error: control the step size with the error estimate filtered by the step's
            iteration matrix, (I - h gamma J)^-1 e (one more mat-vec a step), as Hairer and Wanner
            do in RADAU5 (Solving ODEs II, Section IV.8). The embedded methods of Kvaerno's pairs
            are not L-stable: their stability functions tend to -0.96 (Kvaerno3) and -0.55
            (Kvaerno4) as h lambda -> -inf, where the advancing methods' tend to 0. So a stiff
            component that the step damps correctly (the chamber pressure's 1.3 us relaxation
            after a valve opens) still counts in the estimate at about its size at the step's
            start, and holds h down until it is resolved. The filter divides such a component
            by 1 - h gamma lambda and leaves the slow ones (|h lambda| << 1) as they are. On the
            throughput case's 4 check realizations x 1500 s (fused Kvaerno4, one process): at
            1e-4, 10 % fewer steps (39.0k against 43.4k a realization) and 1.12x the speed, for the
            same wear-profile error (8.6e-3 both, a single crossing; the other realizations
            4.9e-4-7.1e-3 against 6.5e-4-7.7e-3); at 1e-5 and 1e-6, 2 % fewer steps and errors
            within 1e-7 of each other, and no faster. Off by default: with the longer steps the
            solution depends less smoothly on the parameters (4 lanes x 50 s at 1e-6, the wear
            sums' forward-mode tangents in the half-length against central differences: within
            1.4 % with it, 0.7 % without; the differences at h = 3e-3 and 3e-4 within 1.3 % against
            0.5 %). :func:`wecjax.study.fused_solver` turns it on where it pays, with the balance
            (the cuts before 2026-12-23) at tolerances looser than 2e-5. ``tests/test_batched.py`` checks it on a stiff
            transient with a closed form.
        state_tolerance_factors: pairs (state index, factor): those (scaled) states' rtol and atol
            are multiplied by the factor, in the error norm, the samples check and the Newton
            test alike (a per-state tolerance, as CVODES's vector atol). () by default: every
            state at the tolerance given. The wear statistics read the position and the velocity
            (level crossings, int P |V| dt): :func:`wecjax.study.fused_solver` tightens those two
            by 10 at loose tolerances (``benchmarks/README.md``, "2026-12-22, late night").
        model_jacobian: in the streaming statistics, take the model's hand-formed Jacobian where it
            has one (:meth:`wecjax.model.Compressible.jacobian`; ``integrate_batch``'s ``jacobian``)
            instead of forward-mode tangents through its rhs: the same matrix to rounding, for
            less work per step (``benchmarks/iteration_cost.py``, ``benchmarks/README.md``,
            "2026-12-23, later"). False: the tangents.
        differentiation: "forward" (default: ``jax.jvp``/``jax.jacfwd`` through the loop, no
            reverse mode) or "reverse" (``jax.grad``/``jax.vjp`` by the discrete adjoint over the
            recorded accepted steps described in the module docstring; no forward mode). The
            primal solution is the same either way. On the optimiser's design gradient (7
            parameters, 4 x 300 s, one device) reverse mode took 1.3 s against 1.9-2.2 s for
            forward mode, 3.3x its forward solve (``benchmarks/gradient.py``), and its cost does
            not grow with the number of parameters; but it compiles in ~12 s more, so
            ``wecjax optimise`` uses it only when asked (``--gradient reverse``).
        reverse_record_per_sample: with ``differentiation="reverse"``, the accepted steps each
            lane's record holds per sample interval of a solve (plus 4096 for the start-up and
            short solves). The reference machine takes ~1.2 per 0.01 s at 1e-6 and ~2.7 at 1e-7
            over 50 s from rest; if a lane takes more, the gradient is NaN.
        matrix_reuse_factor: None (the default: every step attempt forms its iteration matrix
            M = (I - h gamma J)^-1 afresh), or a factor F > 1: a step keeps the matrix of an
            earlier attempt, with the valve-aware correction's factors formed with it, while
            every running lane of the batch has h gamma within [1/F, F] of the h gamma its
            matrix was formed with, has kept it fewer than ``matrix_reuse_steps`` attempts, and
            did not fail its last attempt's Newton iteration; otherwise every lane forms a
            fresh one (the lanes step in lockstep, so skipping the block inverse saves time
            only where all of them skip it; refreshing all at once keeps them in step). The
            Jacobian is then formed only with a fresh matrix, at the step's start, not in every
            attempt's end pass. The
            valve-aware correction then takes the valves' slopes out of M as M was formed
            (with h gamma kappa of its formation), which keeps the correction consistent with
            M: a matrix formed with 0.5-1.5 times the step's h gamma, consistently so, cost the
            throughput case's 8 lanes at 2e-4 no progress and 0-4 % per iteration, where an M
            whose valve slopes the correction took out at the step's own h gamma collapsed
            the steps at a 5 % mismatch (``benchmarks/matrix_reuse.py``). A reused M only
            changes how the iteration converges, not what it converges to (the same test); but
            the stage tangents of forward mode take ``sensitivity_iterations`` iterations with
            M, so a differentiated solve must not reuse it: the forward-mode rule raises, and
            reverse mode is refused here. With ``filter_error``, a kept matrix formed with a
            larger h gamma (h_m) would divide the estimate's stiff components by more than a
            fresh one, so the filtered estimate is scaled back by max(1, h_m / h): on the
            throughput ensemble at F = 3 that took the realizations over 1 % at 2e-4 from 9 to
            5 (3 with fresh matrices). :func:`wecjax.study.fused_solver` takes F = 1.5 with 32
            attempts at loose tolerances: 0.83x the time per loop iteration for 0.8 % fewer
            simulated seconds, and no worse whole-ensemble accuracy (``benchmarks/README.md``,
            "2026-12-23, night").
        matrix_reuse_steps: with ``matrix_reuse_factor``, the most step attempts a matrix is
            kept for (the Jacobian it was formed from goes stale as the state moves).
    """

    method: str = eqx.field(static=True, default="kvaerno3")
    safety: float = eqx.field(static=True, default=0.9)
    factor_min: float = eqx.field(static=True, default=0.2)
    factor_max: float = eqx.field(static=True, default=10.0)
    factor_min_accepted: float = eqx.field(static=True, default=1.0)
    max_samples_per_step: int = eqx.field(static=True, default=8)
    max_steps: int = eqx.field(static=True, default=100_000)
    newton_iterations: int = eqx.field(static=True, default=3)
    newton_tolerance: float = eqx.field(static=True, default=0.01)
    sensitivity_iterations: int = eqx.field(static=True, default=2)
    first_step: float = eqx.field(static=True, default=1e-4)
    low_rank_newton: bool = eqx.field(static=True, default=True)
    linear_block: bool = eqx.field(static=True, default=True)
    solve_length: float = eqx.field(static=True, default=300.0)
    steps_per_write: int = eqx.field(static=True, default=0)
    max_lanes: int | None = eqx.field(static=True, default=None)
    cut_at_switches: bool = eqx.field(static=True, default=False)
    balance_at_switches: bool = eqx.field(static=True, default=False)
    check_samples_at_switches: bool = eqx.field(static=True, default=False)
    filter_error: bool = eqx.field(static=True, default=False)
    state_tolerance_factors: tuple = eqx.field(static=True, default=())
    model_jacobian: bool = eqx.field(static=True, default=True)
    differentiation: str = eqx.field(static=True, default="forward")
    reverse_record_per_sample: float = eqx.field(static=True, default=4.0)
    matrix_reuse_factor: float | None = eqx.field(static=True, default=None)
    matrix_reuse_steps: int = eqx.field(static=True, default=8)

    def __check_init__(self):
        if self.differentiation not in ("forward", "reverse"):
            raise ValueError(f"differentiation must be 'forward' or 'reverse', got {self.differentiation!r}")
        if not self.reverse_record_per_sample > 0:
            raise ValueError(f"reverse_record_per_sample must be positive, got {self.reverse_record_per_sample}")
        if self.steps_per_write < 0:
            raise ValueError(f"steps_per_write must be >= 0, got {self.steps_per_write}")
        factors = self.state_tolerance_factors
        if not (
            isinstance(factors, tuple)
            and all(
                isinstance(pair, tuple)
                and len(pair) == 2
                and isinstance(pair[0], int)
                and not isinstance(pair[0], bool)
                and pair[0] >= 0
                and isinstance(pair[1], (int, float))
                and pair[1] > 0
                for pair in factors
            )
        ):
            raise ValueError(f"state_tolerance_factors must be a tuple of (state index >= 0, factor > 0) pairs, got {factors!r}")
        if len({i for i, _ in factors}) != len(factors):
            raise ValueError(f"state_tolerance_factors names a state twice: {factors!r}")
        if self.max_lanes is not None and not (isinstance(self.max_lanes, int) and self.max_lanes >= 1):
            raise ValueError(f"max_lanes must be None or a positive int, got {self.max_lanes!r}")
        if self.method not in (*_TABLEAUS, *_ESDIRK):
            raise ValueError(f"method must be one of {sorted(_ESDIRK)} or {sorted(_TABLEAUS)}, got {self.method!r}")
        if not (isinstance(self.newton_iterations, int) and self.newton_iterations >= 2):
            # The convergence test needs a contraction rate, so the second iteration is the first that can pass it.
            raise ValueError(f"newton_iterations must be an int >= 2, got {self.newton_iterations!r}")
        if not (isinstance(self.sensitivity_iterations, int) and self.sensitivity_iterations >= 2):
            raise ValueError(f"sensitivity_iterations must be an int >= 2, got {self.sensitivity_iterations!r}")
        if self.max_samples_per_step < 2:
            raise ValueError("max_samples_per_step must be at least 2")
        if not 0 < self.factor_min < 1 < self.factor_max:
            raise ValueError("need 0 < factor_min < 1 < factor_max")
        if not self.factor_min <= self.factor_min_accepted <= 1:
            raise ValueError("need factor_min <= factor_min_accepted <= 1")
        if not self.solve_length > 0:
            raise ValueError(f"solve_length must be positive [s], got {self.solve_length}")
        if self.matrix_reuse_factor is not None:
            if not (isinstance(self.matrix_reuse_factor, (int, float)) and self.matrix_reuse_factor > 1):
                raise ValueError(f"matrix_reuse_factor must be None or a number > 1, got {self.matrix_reuse_factor!r}")
            if self.method not in _ESDIRK:
                raise ValueError(f"matrix_reuse_factor needs a Kvaerno method (an iteration matrix), got {self.method!r}")
            if self.differentiation != "forward":
                raise ValueError(
                    "matrix_reuse_factor is for solves that are not differentiated; it needs differentiation='forward' (and then no jax.jvp through the solve)"
                )
        if not (isinstance(self.matrix_reuse_steps, int) and self.matrix_reuse_steps >= 1):
            raise ValueError(f"matrix_reuse_steps must be an int >= 1, got {self.matrix_reuse_steps!r}")

    def chunks_per_solve(self, n_chunks: int, chunk: float) -> int:
        """How many of ``n_chunks`` streaming chunks of ``chunk`` seconds one batched solve spans:
        the largest divisor of ``n_chunks`` whose span is at most ``solve_length`` (at least 1)."""
        fits = [k for k in range(1, n_chunks + 1) if n_chunks % k == 0 and k * chunk <= self.solve_length * (1 + 1e-12)]
        return max(fits, default=1)

    @property
    def tableau(self) -> RosenbrockTableau:
        return _TABLEAUS[self.method]

    @property
    def uses_newton(self) -> bool:
        """Whether the method has implicit stages solved by Newton iterations (the ESDIRKs)."""
        return self.method in _ESDIRK

    @property
    def order(self) -> int:
        return _ESDIRK[self.method][1] if self.method in _ESDIRK else 3


class BatchedSolution(eqx.Module):
    """Samples of a batch of solves on t0 + i sample_dt, i = 0..n_samples.

    ys: scaled states, shape (B, n_samples + 1, n), NaN where a lane never got (after a
    failure or its event); status: 1 reached the end, 2 failed
    (step budget or step size collapse or non-finite state), 3 the event fired; num_steps,
    num_rejected: per lane; h: the step size each lane would take next (carry it into the
    next call for a warm start). step_t, step_u: with ``trace_steps`` = N > 0, the end time
    and scaled state of each lane's first N accepted steps, (B, N) and (B, N, n), NaN past the
    last one (a diagnostic: ``benchmarks/step_anatomy.py``); None otherwise.
    """

    ys: jax.Array
    status: jax.Array
    num_steps: jax.Array
    num_rejected: jax.Array
    h: jax.Array
    step_t: jax.Array | None = None
    step_u: jax.Array | None = None
    record: tuple | None = None


def inverse(w):
    """Inverses of a batch of small matrices, batch axis last: ``w`` has shape (n, n, B).

    Gauss-Jordan elimination without pivoting, as n rank-one updates of the whole (n, n, B)
    array, so XLA runs a few fused element-wise loops over contiguous lanes instead of one
    LAPACK call per lane (on this CPU: 36 us for 64 lanes of 13 x 13 against 98 us for the
    batched LAPACK solve; then each solve is a 3 us mat-vec instead of a triangular solve).
    No pivoting is safe for the Newton matrix I - h gamma J (and the Rosenbrock matrix
    I / (h gamma) - J) when h is small enough: the matrix is then diagonally dominant. A zero
    or tiny pivot gives non-finite stages, which the integrator rejects, shrinking h.
    """
    n = w.shape[0]
    for k in range(n):
        p = 1.0 / w[k, k]
        row = (w[k] * p).at[k].set(p)
        col = w[:, k]
        w = w - col[:, None] * row[None]
        w = w.at[:, k].set(-col * p)
        w = w.at[k].set(row)
    return w


def matvec(m, x):
    """``m @ x`` lane by lane for m (n, n, B) and x (n, B)."""
    return jnp.einsum("ijb,jb->ib", m, x)


def _lanes_first(m):
    """A matrix (n, n, B) that several mat-vecs use, laid out lanes first: (B, n, n).

    XLA's CPU dot wants its batch dimension major, so for a lanes-last matrix (the layout in
    which :func:`inverse`'s element-wise updates vectorise over lanes) it inserts copies into a
    lanes-first layout for the mat-vecs. Moved here once per step, the matrix is in the layout
    every mat-vec of the step takes. On the throughput case (8 lanes x 600 s at 1e-4,
    ``benchmarks/code_ab.py``, 6 rounds): 1.045x the realization-s per wall-s (1.015-1.088x;
    ``code_ab_lanes_first_2026-12-22.json``). Only the ESDIRK path uses it; the Rosenbrock
    stages (not a default) keep their lanes-last matrix, unmeasured."""
    return jnp.moveaxis(m, -1, 0)


def _matvec_lanes_first(m, x):
    """``m @ x`` lane by lane for m (B, n, n) (:func:`_lanes_first`) and x (n, B)."""
    return jnp.einsum("bij,jb->ib", m, x)


def _check_support(support, n: int):
    """A low-rank term's support, checked: for each column k, the states (rows) in which a_k and
    b_k may be nonzero, as a tuple of tuples of ints (static), or None (dense)."""
    if support is None:
        return None
    out = tuple(tuple(int(j) for j in rows) for rows in support)
    if not out or any(not rows or min(rows) < 0 or max(rows) >= n or len(set(rows)) != len(rows) for rows in out):
        raise ValueError(f"low_rank_support must give each column distinct rows in [0, {n}), got {support!r}")
    return out


def _low_rank_dot(b, v, support):
    """b_k^T v_k for each column k of the low-rank factor b (n, m, B), with v (n, B) the same
    vector for every column or (n, m, B) one per column: (m, B). With ``support``
    (:func:`_check_support`) only the rows each column can be nonzero in are summed: for the
    compressible model's valves two of 13, as a few products instead of a contraction."""
    if support is None:
        return jnp.einsum("jkb,jb->kb", b, v) if v.ndim == 2 else jnp.einsum("jkb,jkb->kb", b, v)
    if len(support) != b.shape[1]:
        raise ValueError(f"low_rank_support has {len(support)} columns, the low-rank factors {b.shape[1]}")
    at = (lambda j, k: v[j]) if v.ndim == 2 else (lambda j, k: v[j, k])  # noqa: E731
    return jnp.stack([sum(b[j, k] * at(j, k) for j in rows) for k, rows in enumerate(support)])


def _inverse_times_low_rank(m_inv, a, support):
    """M a_k for M (B, n, n) (:func:`_lanes_first`) and the columns a_k of a (n, m, B): (n, m, B);
    with ``support``, as a sum of M's columns at each a_k's nonzero rows."""
    if support is None:
        return jnp.einsum("bij,jkb->ikb", m_inv, a)
    if len(support) != a.shape[1]:
        raise ValueError(f"low_rank_support has {len(support)} columns, the low-rank factors {a.shape[1]}")
    return jnp.stack([sum(m_inv[:, :, j].T * a[j, k][None] for j in rows) for k, rows in enumerate(support)], axis=1)


# A Newton step that would take a check valve across its kink (its pressure drop through zero) is
# cut short, once per valve and stage, to land this fraction of the drop short of the kink, on the
# open side (see _newton).
_KINK_MARGIN = 1e-3


def _newton(f, kappa, balance, integrator, support, z, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, live):
    """Simplified Newton on the stage equation z - base - hg f(t_i, z, args, *f_consts) = 0 from
    the predictor z, lane by lane (arrays batch-last), with the iteration matrix ``m_inv`` =
    (I - hg J)^-1 (lanes first, (B, n, n): :func:`_lanes_first`), at most
    ``integrator.newton_iterations`` iterations and the convergence test ``.newton_tolerance``;
    a lane whose iteration has not converged rejects its step.
    Straight-line code that XLA fuses, lanes iterating in lockstep. The first three iterations
    always run; the rest run, all lanes together, in a loop that stops once every lane in
    ``live`` has converged or failed (a converged lane's iterate stops moving, so stopping
    changes no lane's result). On 8 lanes x 300 s at 1e-4 with at most 5 iterations: 0.35-0.37 s
    with that loop, the same with the two extra iterations under one conditional (which compiled
    in 33 s against 29-30 s), 0.36 s with each iteration after the second under its own
    conditional, and 0.376 s with all 5 unconditional (with at most 3: 0.38-0.40 s).

    ``correction``: None, or (kappa0, M a, b, b^T M a) of the valve-aware iteration, with
    ``kappa(z, args, *k_consts)`` -> (slopes, switches) at an iterate, and ``support`` the rows
    of a and b that can be nonzero (or None: :func:`_low_rank_dot`). Each iteration then uses
    the iteration matrix corrected for the slopes at its iterate (:func:`_newton_update`), and a
    step that takes a switch s_k (a valve's pressure drop, b_k^T z to first order) across zero
    is cut to land a fraction ``_KINK_MARGIN`` of s_k short of zero on the open side (s > 0),
    once per valve and stage (``integrator.cut_at_switches``; with ``balance``, the model's
    ``low_rank_balance`` called as ``balance(c, g, args, *b_consts)``, and
    ``integrator.balance_at_switches``, each iteration instead takes the laws at their balance,
    :func:`_balanced_update`, and nothing is cut). Without the cut the iteration cycles: from
    a shut valve the iterate jumps far into the open side, where the turbulent law's tangent,
    concave, throws it back shut, and so on (measured on 8 lanes x 100 s at 1e-4: 95 % of rejected steps were
    Newton failures, nearly all such two-cycles). From the kink the open (laminar) slope takes
    it to the stage in one more iteration, or a little past it into the shut side when the valve
    stays shut, where the next iteration is linear. The contraction rate is not measured across
    a cut step (it would read as divergence or convergence where there is neither).
    Returns (z, converged and finite)."""
    kinks = correction is not None

    def iterate(c):
        z, dnorm_prev, conv, ok, fresh, cut = c
        slopes = switch = None
        if kinks:
            slopes, switch = kappa(z, args, *k_consts)
        r = z - base - hg * f(t_i, z, args, *f_consts)
        if balance is not None and switch is not None:
            dz = -_balanced_update(balance, r, switch, hg, m_inv, correction, args, b_consts, support)
        else:
            dz = -_newton_update(f, kappa, z, r, hg, m_inv, correction, args, k_consts, slopes, support)
        was_cut = jnp.zeros(hg.shape, bool)
        if switch is not None and integrator.cut_at_switches and balance is None:
            switch_new = switch + _low_rank_dot(correction[2], dz, support)
            cross = ((switch > 0) != (switch_new > 0)) & ~cut
            frac = switch / jnp.where(cross, switch - switch_new, 1.0) * (1.0 - _KINK_MARGIN * jnp.sign(switch))
            a = jnp.min(jnp.where(cross, frac, 1.0), axis=0)
            cut = cut | (cross & (frac <= a[None]))
            was_cut = a < 1.0
            dz = dz * jnp.clip(a, 0.0, 1.0)[None]
        dnorm = jnp.max(jnp.abs(dz / sc), axis=0)
        rate = dnorm / jnp.maximum(dnorm_prev, 1e-300)
        z = jnp.where(conv, z, z + dz)
        ok = ok & (conv | fresh | (rate <= 2.0))
        eta = jnp.minimum(rate, 0.99) / (1 - jnp.minimum(rate, 0.99))
        # A cut step says nothing about convergence, not even a zero one (a drop exactly at zero, as
        # at rest in the initial state, gives a cut to the kink itself).
        conv = conv | (~was_cut & ((~fresh & (eta * dnorm < integrator.newton_tolerance)) | (dnorm <= 1e-10)))
        ok = ok & jnp.isfinite(dnorm)
        return z, dnorm, conv, ok, was_cut, cut

    shape = hg.shape
    c = (
        z,
        jnp.full(shape, jnp.inf, z.dtype),
        jnp.zeros(shape, bool),
        jnp.ones(shape, bool),
        jnp.ones(shape, bool),
        jnp.zeros(correction[0].shape, bool) if kinks else None,
    )
    for _ in range(min(3, integrator.newton_iterations)):
        c = iterate(c)
    if integrator.newton_iterations > 3:

        def unfinished(wc):
            i, c = wc
            return (i < integrator.newton_iterations - 3) & ~jnp.all(c[2] | ~c[3] | ~live)

        _, c = jax.lax.while_loop(unfinished, lambda wc: (wc[0] + 1, iterate(wc[1])), (jnp.zeros((), jnp.int32), c))
    z, _, conv, ok = c[:4]
    return z, conv & ok


def _balanced_update(balance, r, switch, hg, m_inv, correction, args, b_consts, support):
    """The Newton update of the valve-aware iteration with each switching law at its balance
    rather than on its tangent: the stage equation linearised in everything but the laws' flows
    q_k(s_k), which enter it exactly, as hg a_k q_k. Term by term (as :func:`_newton_update`),
    with M_0 = (M^-1 + hg kappa0_k a_k b_k^T)^-1 the iteration matrix without law k's slope,
    b_k^T M_0 = b_k^T M / D_k and M_0 a_k = M a_k / D_k, D_k = 1 + hg kappa0_k b_k^T M a_k: the
    step dz = -M_0 r + hg M_0 a_k (q_k' - q_k) takes s_k to s_k' = c_k + g_k q_k', with
    c_k = s_k - b_k^T M r / D_k - g_k q_k and the compliance g_k = hg b_k^T M a_k / D_k, and
    ``balance(c, g, args, *b_consts)`` gives the flow q_k' of that balance (the model's
    ``low_rank_balance``). So dz = -M r + M a_k hg (kappa0_k b_k^T M r + q_k' - q_k) / D_k,
    which is :func:`_newton_update`'s step when q_k is linear in s_k, with slope kappa_k.
    For a check valve, whose turbulent law is concave, the tangent from a shut valve throws the
    iterate far into the open side and back; the balance lands it where the valve's flow
    matches the pressure change that flow makes. Returns the update (dz = -update)."""
    kappa0, m_a, lr_bv, b_m_a = correction
    m_r = _matvec_lanes_first(m_inv, r)
    rho = _low_rank_dot(lr_bv, m_r, support)
    d = 1.0 + hg * kappa0 * b_m_a
    g = jnp.minimum(hg * b_m_a / d, 0.0)  # <= 0 for a law that lowers its own drop
    q = balance(switch, jnp.zeros_like(switch), args, *b_consts)
    q_new = balance(switch - rho / d - g * q, g, args, *b_consts)
    return m_r - jnp.einsum("ikb,kb->ib", m_a, hg * (kappa0 * rho + q_new - q) / d)


def _newton_update(f, kappa, z, r, hg, m_inv, correction, args, k_consts, slopes=None, support=None):
    """The iteration matrix applied to a residual r at the iterate z: M r, or with the valve-aware
    correction (M^-1 - hg dk_k a_k b_k^T)^-1 r = M r + M a_k hg dk_k b_k^T M r / (1 - hg dk_k b_k^T M a_k)
    for the slopes' change dk = kappa(z) - kappa0 (Sherman-Morrison, term by term); ``slopes``:
    kappa(z) if already at hand; ``support``: as in :func:`_newton`."""
    dz = _matvec_lanes_first(m_inv, r)
    if correction is not None:
        kappa0, m_a, lr_bv, b_m_a = correction
        if slopes is None:
            slopes = kappa(z, args, *k_consts)[0]
        dk = (slopes - kappa0) * hg
        dz = dz + jnp.einsum("ikb,kb->ib", m_a, dk * _low_rank_dot(lr_bv, dz, support) / (1.0 - b_m_a * dk))
    return dz


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2, 3, 4, 5))
def _staggered_newton(
    f, kappa, balance, integrator, support, jac, z, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, j_consts, live, known=None
):
    """:func:`_newton`, whose tangent is not that of its iterations but the staggered one (as
    CVODES's staggered corrector): after the stage has converged to z*,
    ``integrator.sensitivity_iterations`` iterations of the linearised stage equation at z*,
    dz - dbase - d(hg) f - hg (J(z*) dz + f_args dargs + ...) = 0, with the same iteration
    matrix, from the predictor's tangent. The primal solve carries no tangents.
    ``jac``: the hand-formed Jacobian, ``jac(t, z, args, *j_consts) -> (n, n, B)``, or None (the
    rhs's linearisation at z*). With it, J(z*) dz is that matrix's product, whose transpose in
    reverse mode is a mat-vec instead of a VJP of the rhs (the same to rounding).
    ``known``: the converged stage z* itself, if already known (the reverse pass's replay of an
    accepted step takes its stages from the record): no Newton iterations then, only the
    tangent (its own tangent is not used)."""
    if known is not None:
        return known, jnp.ones(hg.shape, bool)
    return _newton(f, kappa, balance, integrator, support, z, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, live)


def _is_zero(t):
    return isinstance(t, jax.custom_derivatives.SymbolicZero)


def _jvp_nonzero(fun, primals, tangents):
    """``jax.jvp(fun, primals, tangents)`` along the leaves whose tangents are not symbolic zeros
    only (the others held at their primal values); (fun(*primals), None) if there are none."""
    leaves, tree = jax.tree_util.tree_flatten(primals)
    dleaves = jax.tree_util.tree_leaves(tangents, is_leaf=_is_zero)
    live = [i for i, d in enumerate(dleaves) if not _is_zero(d)]
    if not live:
        return fun(*primals), None

    def along(*xs):
        full = list(leaves)
        for i, x in zip(live, xs):
            full[i] = x
        return fun(*jax.tree_util.tree_unflatten(tree, full))

    return jax.jvp(along, [leaves[i] for i in live], [dleaves[i] for i in live])


def _staggered_newton_jvp(f, kappa, balance, integrator, support, jac, primals, tangents):
    # Symbolic zeros: most of the arguments (the excitation table, often the time) have no
    # tangent, and instantiating zeros the size of the table at every stage would cost more
    # than the tangent itself.
    if integrator.matrix_reuse_factor is not None:
        raise ValueError(
            "FusedSolver(matrix_reuse_factor=...) is for solves that are not differentiated: a stage's "
            "tangent takes sensitivity_iterations iterations with the reused matrix"
        )
    z0, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, j_consts, live, known = primals
    dz0, dbase, dt_i, dhg, _, _, _, dargs, df_consts, _, _, _, _, _ = tangents
    z, good = _staggered_newton.fun(
        f, kappa, balance, integrator, support, jac, z0, base, t_i, hg, sc, m_inv, correction, args, f_consts, k_consts, b_consts, j_consts, live, known
    )
    fz, f_others = _jvp_nonzero(lambda tt, aa, cc: f(tt, z, aa, *cc), (t_i, args, f_consts), (dt_i, dargs, df_consts))
    forcing = jnp.zeros_like(z) if _is_zero(dbase) else dbase
    if not _is_zero(dhg):
        forcing = forcing + dhg * fz
    if f_others is not None:
        forcing = forcing + hg * f_others
    if jac is None:
        _, jac_z = jax.linearize(lambda zz: f(t_i, zz, args, *f_consts), z)
    else:  # the hand-formed Jacobian at z (n, n, B): its transpose is a mat-vec, not a VJP of the rhs
        jz = jax.lax.stop_gradient(jac(t_i, z, args, *j_consts))
        jac_z = lambda w: jnp.einsum("ijb,jb->ib", jz, w)  # noqa: E731
    w = jnp.zeros_like(z) if _is_zero(dz0) else dz0
    for _ in range(integrator.sensitivity_iterations):
        r = w - forcing - hg * jac_z(w)
        w = w - _newton_update(f, kappa, z, r, hg, m_inv, correction, args, k_consts, support=support)
    return (z, good), (w, np.zeros(good.shape, jax.dtypes.float0))


_staggered_newton.defjvp(_staggered_newton_jvp, symbolic_zeros=True)


def _check_block(block, n: int):
    """The block's static structure, checked: (indices, the other states)."""
    idx = tuple(int(j) for j in block.indices)
    rest = [j for j in range(n) if j not in idx]
    if not idx or len(set(idx)) != len(idx) or not all(0 <= j < n for j in idx):
        raise ValueError(f"linear_block's indices must be distinct states in [0, {n}), got {idx}")
    if block.input not in rest or block.output not in rest:
        raise ValueError(f"linear_block's input and output must be states outside the block, got {block.input}, {block.output}")
    if jnp.shape(block.columns) != (n, len(idx)):
        raise ValueError(f"linear_block's columns must have shape ({n}, {len(idx)}), got {jnp.shape(block.columns)}")
    return idx, rest


def jacobian_pass(rhs, n: int, linear_block=None, time_derivative: bool = True, jacobian=None):
    """The per-lane ``(t, u, args) -> (f, (df/dt, df/du))`` of a step's start: one forward-mode
    pass, with tangents along t and every state, or with a ``linear_block``
    (:class:`wecjax.model.LinearBlock`) along t and the states outside it only (the block's
    columns are given). Under ``jax.jvp`` the value carries tangents; df/dt and the Jacobian
    only build the iteration matrices and are held fixed (no second derivatives are formed).
    ``time_derivative=False``: no tangent along t, and zeros for df/dt (only the Rosenbrock
    stages use it; for the ESDIRKs it would be one tangent in 8 of the compressible model's
    pass, and the only one through the excitation table).
    ``jacobian``: a per-lane ``jacobian(t, u, args) -> df/du`` (n, n) formed by hand (e.g.
    :meth:`wecjax.model.Compressible.jacobian`, which costs less than the tangents through the
    whole rhs): the pass then evaluates the rhs, that, and df/dt by one tangent along t if asked."""
    if jacobian is not None:

        def given(t, u, a):
            if time_derivative:
                f, dfdt = jax.jvp(lambda tt: rhs(tt, u, a), (t,), (jnp.ones_like(t),))
            else:
                f = rhs(t, u, a)
                dfdt = jnp.zeros_like(f)
            return f, jax.lax.stop_gradient((dfdt, jacobian(t, jax.lax.stop_gradient(u), a)))

        return given
    value_and_jacobians = functools.partial(_value_and_jacobians, time_derivative=time_derivative)
    if linear_block is None:

        def full(t, u, a):
            f, derivs = value_and_jacobians(lambda tt, y: rhs(tt, y, a), t, u)
            return f, jax.lax.stop_gradient(derivs)

        return full
    idx, rest = _check_block(linear_block, n)
    block_cols = jax.lax.stop_gradient(linear_block.columns)
    sel = np.asarray(rest)

    def reduced(t, u, a):
        def with_rest(uv):
            # u with its `rest` entries replaced by uv, built by slicing and concatenation (no
            # scatter: a loop body free of scatters can be compiled as one kernel on CPU).
            return jnp.concatenate([uv[rest.index(j), None] if j in rest else u[j, None] for j in range(n)])

        f, (dfdt, jac_rest) = value_and_jacobians(lambda tt, uv: rhs(tt, with_rest(uv), a), t, u[sel])
        cols = {j: jac_rest[:, i] for i, j in enumerate(rest)} | {j: block_cols[:, i] for i, j in enumerate(idx)}
        return f, jax.lax.stop_gradient((dfdt, jnp.stack([cols[j] for j in range(n)], axis=1)))

    return reduced


def block_inverse(w, linear_block):
    """``inverse(w)`` for w = alpha I + beta J, batch axis last (n, n, B), where J has the
    structure of a :class:`wecjax.model.LinearBlock` (r: its states, c: the others): the rows
    r of w meet c only in the input's column and the columns r meet c only in the output's row.
    So w_rc = w_r,in e_in^T and w_cr = e_out w_out,r^T are rank one, and by the Schur complement

        S = w_cc - w_cr w_rr^-1 w_rc   (w_cc with w_out,r . p taken off its (out, in) entry),
        p = w_rr^-1 w_r,in,   q^T = w_out,r^T w_rr^-1,
        w^-1 = [[S^-1, -S^-1 e_out q^T], [-p e_in^T S^-1, w_rr^-1 + (S^-1)_in,out p q^T]]

    it takes two Gauss-Jordan inverses of sizes k and n - k and outer products, instead of one
    of size n: 13 us against 28 us for 32 lanes of the 13-state model (k = 6; 16 against 29
    us for 64). Without pivoting, as :func:`inverse`."""
    n = w.shape[0]
    idx, rest = _check_block(linear_block, n)
    r, c = np.asarray(idx), np.asarray(rest)
    c_in, c_out = rest.index(linear_block.input), rest.index(linear_block.output)
    inv_rr = inverse(w[np.ix_(r, r)])
    p = jnp.einsum("ijb,jb->ib", inv_rr, w[r, linear_block.input])
    q = jnp.einsum("jb,jkb->kb", w[linear_block.output, r], inv_rr)
    inv_cc = inverse(w[np.ix_(c, c)].at[c_out, c_in].add(-jnp.sum(w[linear_block.output, r] * p, axis=0)))
    inv_cr = -inv_cc[:, c_out][:, None] * q[None]
    inv_rc = -p[:, None] * inv_cc[c_in][None]
    inv_rr = inv_rr + p[:, None] * (inv_cc[c_in, c_out] * q)[None]
    full = jnp.concatenate([jnp.concatenate([inv_cc, inv_cr], axis=1), jnp.concatenate([inv_rc, inv_rr], axis=1)], axis=0)
    back = np.argsort(np.concatenate([c, r]))
    return full[back][:, back]


class _Lanes(eqx.Module):
    """The integrator's per-lane state; vectors are (n, B), the Jacobian (n, n, B)."""

    t: jax.Array
    u: jax.Array
    f: jax.Array
    dfdt: jax.Array
    jac: jax.Array
    h: jax.Array
    inv_err_prev: jax.Array
    rejected_last: jax.Array
    next_sample: jax.Array
    status: jax.Array
    num_steps: jax.Array
    num_rejected: jax.Array
    # With FusedSolver.matrix_reuse_factor: the iteration matrix kept from an earlier attempt and
    # what it was formed with (_step_functions' esdirk_stages); None otherwise.
    matrix: tuple | None = None


def _hermite(theta, ends):
    """Cubic Hermite samples (..., K, n, B) at theta (..., K, 1, B) on the ends (..., 4, n, B)
    (u0, h f0, u1, h f1) of steps."""
    th2, th3 = theta * theta, theta * theta * theta
    e = lambda i: ends[..., i, None, :, :]  # noqa: E731
    return (2 * th3 - 3 * th2 + 1) * e(0) + (th3 - 2 * th2 + theta) * e(1) + (-2 * th3 + 3 * th2) * e(2) + (th3 - th2) * e(3)


def _sample_slots(t0, sample_dt: float, n_samples: int, k_max: int, next_sample, t, h, t1, accept):
    """The sample slots of steps (t, t + h] ending at t1, lanes (B,): the indices (K, B) of the
    ``k_max`` samples from ``next_sample`` on (samples at t0 + i sample_dt), their positions
    theta (K, 1, B) in the steps, and whether each is inside an ``accept``-ed step (and the
    grid). One place for the solve's writes and the reverse pass's replays, which must agree."""
    idx = next_sample[None] + jnp.arange(k_max)[:, None]
    ts = t0 + idx * sample_dt
    inside = accept[None] & (idx <= n_samples) & (ts <= t1[None] + 1e-9 * sample_dt)
    theta = jnp.clip((ts - t[None]) / h[None], 0.0, 1.0)[:, None]
    return idx, theta, inside


def _tolerances(integrator: FusedSolver, rtol, atol, n: int):
    """(rtol, atol) per state, shape (n, 1) against the lanes-last states, with
    ``integrator.state_tolerance_factors``; the scalars themselves when there are none."""
    if not integrator.state_tolerance_factors:
        return rtol, atol
    w = np.ones((n, 1))
    for i, factor in integrator.state_tolerance_factors:
        if i >= n:
            raise ValueError(f"state_tolerance_factors names state {i}, but there are {n} states")
        w[i] = factor
    return rtol * w, atol * w


def _inner_stages(integrator: FusedSolver) -> int:
    """How many implicit stages a step of ``integrator``'s method has before its last (which is
    the step's end): what the reverse pass's record keeps besides the end; 0 for a Rosenbrock
    method, whose stages are linear solves."""
    return 0 if integrator.method in _TABLEAUS else len(_ESDIRK[integrator.method][0].b_sol) - 2


def _step_functions(
    rhs,
    args,
    n: int,
    integrator: FusedSolver,
    rtol,
    atol,
    low_rank_jacobian,
    low_rank_switches,
    linear_block,
    dtype,
    low_rank_support=None,
    jacobian=None,
    low_rank_balance=None,
):
    """The per-lane functions of a step, vmapped so that vectors come out batch-last ((n, B),
    (n, n, B)): (f_b, fj_b, kappa_b, stages, initial_matrix) with f_b(t, u, args) the rhs, fj_b(t, u, args) ->
    (f, (df/dt, df/du)) the step's start pass, kappa_b(u, args) -> (slopes, switches) or None,
    stages(lanes, h, running, known=None) -> (u1, error estimate, solved, interior stage or None,
    kept matrix or None, inner stages or None) one step's stages on ``args`` (``known``: the
    converged implicit stages, if known, the last of them the step's end: then no Newton
    iterations; "inner stages": the converged implicit stages before the last, (S, n, B), for the
    reverse pass's record), and initial_matrix(lanes) the ``_Lanes.matrix`` a solve
    starts with (``FusedSolver.matrix_reuse_factor``). :func:`integrate_batch` steps with them, and the reverse pass
    (:func:`_reverse_bwd`) replays accepted steps with them."""
    rtol, atol = _tolerances(integrator, rtol, atol, n)  # per state, if the integrator asks
    eye = jnp.eye(n, dtype=dtype)[:, :, None]

    # Per-lane functions, vmapped so that vectors come out batch-last: (n, B), (n, n, B).
    f_b = jax.vmap(rhs, in_axes=(0, 1, 0), out_axes=1)
    value_and_frozen_jacobians = jacobian_pass(rhs, n, linear_block, time_derivative=integrator.method in _TABLEAUS, jacobian=jacobian)
    invert = inverse if linear_block is None else (lambda w: block_inverse(w, linear_block))

    fj_b = jax.vmap(value_and_frozen_jacobians, in_axes=(0, 1, 0), out_axes=(1, (1, 2)))
    # The hand-formed Jacobian for the stages' tangents, in reverse mode only: there the transpose
    # of its product is a mat-vec where the rhs's linearisation would transpose to a VJP of the
    # rhs (the design gradient 1.085x as fast); under forward mode's 7 tangents the linearisation
    # costs less than forming J at every stage (0.90x) (benchmarks/README.md, "2026-12-24, late").
    jb_b = None if jacobian is None or integrator.differentiation != "reverse" else jax.vmap(jacobian, in_axes=(0, 1, 0), out_axes=2)  # (n, n, B)
    lr_b = None if low_rank_jacobian is None else jax.vmap(lambda u, a: jax.lax.stop_gradient(low_rank_jacobian(u, a)), in_axes=(1, 0), out_axes=(1, 2, 2))
    if low_rank_switches is None and low_rank_jacobian is not None:
        low_rank_switches = lambda u, a: (low_rank_jacobian(u, a)[0], None)  # noqa: E731
    kappa_b = None if low_rank_switches is None else jax.vmap(lambda u, a: jax.lax.stop_gradient(low_rank_switches(u, a)), in_axes=(1, 0), out_axes=1)
    balance_b = (
        None
        if low_rank_balance is None or not integrator.balance_at_switches
        else jax.vmap(lambda c, g, a: jax.lax.stop_gradient(low_rank_balance(c, g, a)), in_axes=(1, 1, 0), out_axes=1)
    )

    def rosenbrock_stages(s: _Lanes, h, running, known=None):
        tab = integrator.tableau
        w_inv = invert(eye / (h * tab.gamma) - s.jac)
        us = []
        for i in range(tab.stages):
            if i == 0 or (tab.alpha[i] == 0 and not np.any(tab.a[i, :i])):
                r = s.f
            else:
                y_i = s.u + sum(tab.a[i, j] * us[j] for j in range(i) if tab.a[i, j] != 0)
                r = f_b(s.t + tab.alpha[i] * h, y_i, args)
            for j in range(i):
                if tab.c[i, j] != 0:
                    r = r + (tab.c[i, j] / h) * us[j]
            if tab.gamma_i[i] != 0:
                r = r + (h * tab.gamma_i[i]) * s.dfdt
            us.append(matvec(w_inv, r))
        u1 = s.u + sum(tab.m[i] * us[i] for i in range(tab.stages) if tab.m[i] != 0)
        e = sum(tab.e[i] * us[i] for i in range(tab.stages) if tab.e[i] != 0)
        if integrator.filter_error:  # (I - h gamma J)^-1 e, with w_inv = h gamma (I - h gamma J)^-1
            e = matvec(w_inv, e) / (h * tab.gamma)
        return u1, e, jnp.ones(h.shape, bool), None, None, None

    def esdirk_matrix(s: _Lanes, hg, jac=None):
        """The iteration matrix M = (I - hg J)^-1 at the step's start (lanes first), with J
        ``jac`` or else ``s.jac``, and the valve-aware correction's factors formed with it,
        (kappa0, M a, b, b^T M a), or None."""
        m_inv = _lanes_first(invert(eye - hg * (s.jac if jac is None else jac)))
        if lr_b is None:
            return m_inv, None
        # J = (rest) + a diag(kappa) b^T, with kappa jumping as valves open and shut: each
        # iteration corrects M for kappa at its iterate, term by term (Sherman-Morrison; exact
        # when one kappa has changed since the step's start, an approximation when several have).
        kappa0, lr_a, lr_bv = lr_b(s.u, args)
        m_a = _inverse_times_low_rank(m_inv, lr_a, low_rank_support)  # M a_k
        return m_inv, (kappa0, m_a, lr_bv, _low_rank_dot(lr_bv, m_a, low_rank_support))  # ..., b_k^T M a_k

    def kept_matrix(s: _Lanes, hg, jac=None):
        """``esdirk_matrix`` as ``_Lanes.matrix`` keeps it (FusedSolver.matrix_reuse_factor):
        (M, hg, factors or None), the valves' slopes as hg kappa0 of the matrix's formation."""
        m, lo = esdirk_matrix(s, hg, jac)
        return m, hg, None if lo is None else (hg * lo[0], *lo[1:])

    def esdirk_stages(s: _Lanes, h, running, known=None):
        # Kvaerno ESDIRK: z_i = y0 + h sum_j a_ij k_j + h gamma k_i, k_i = f(t0 + c_i h, z_i), by
        # simplified Newton with M = (I - h gamma J)^-1 from the step's start. ``known``: the
        # converged z_1 ... z_{s-1} if known (a replay of an accepted step: the recorded inner
        # stages and the step's end, which is the last stage, the methods being stiffly accurate).
        tab = _ESDIRK[integrator.method][0]
        g = float(tab.a_diagonal[1])
        hg = h * g
        matrix = None
        if s.matrix is None:
            m_inv, correction = esdirk_matrix(s, hg)
        else:
            # FusedSolver.matrix_reuse_factor: keep the matrix of an earlier attempt unless some
            # running lane needs a fresh one, then form it for all (a conditional on all lanes).
            m_prev, hg_prev, low_prev, age, failed = s.matrix
            factor = integrator.matrix_reuse_factor
            moved = (hg > factor * hg_prev) | (hg * factor < hg_prev)
            stale = running & (moved | (age >= integrator.matrix_reuse_steps) | failed)

            def fresh(_):
                # The Jacobian too is formed only here (the end pass forms only f): fj_b's value
                # is unused, and XLA drops it.
                return *kept_matrix(s, hg, fj_b(s.t, s.u, args)[1][1]), jnp.zeros_like(age)

            m_inv, hg_m, low, age = jax.lax.cond(jnp.any(stale), fresh, lambda _: (m_prev, hg_prev, low_prev, age), None)
            matrix = (m_inv, hg_m, low, age + 1)
            correction = None if low is None else (low[0] / hg, *low[1:])
        # Under jax.jvp a stage's tangent comes from the linearised stage equation at the converged
        # stage (a custom_jvp, to which the functions' closed-over values, the parameters among
        # them, are passed as explicit arguments).
        f_c, f_consts = jax.closure_convert(f_b, s.t, s.u, args)
        j_c, j_consts = (None, ()) if jb_b is None else jax.closure_convert(jb_b, s.t, s.u, args)
        k_c, k_consts = (None, ()) if kappa_b is None else jax.closure_convert(kappa_b, s.u, args)
        b_c, b_consts = (None, ()) if balance_b is None or correction is None else jax.closure_convert(balance_b, correction[0], correction[0], args)
        ks = [s.f]
        zs = []
        conv_all = jnp.ones(h.shape, bool)
        interior = None  # (c, z) of the first stage strictly inside the step
        for i in range(1, len(tab.b_sol)):
            base = s.u + h * sum(float(tab.a_lower[i - 1][j]) * ks[j] for j in range(i))
            # Predictor z = y0 + h sum_j a_pred_ij k_j. (diffrax's own use of a_pred, extrapolating
            # k_i so that z = base + h gamma k_i, was measured worse on 64 lanes x 100 s: 14 %
            # more steps at 1e-3, 5 % at 1e-5, and more rejections.)
            z = s.u + h * sum(float(tab.a_predictor[i - 1][j]) * ks[j] for j in range(i))
            t_i = s.t + float(tab.c[i - 1]) * h
            sc = atol + rtol * jnp.abs(s.u)

            z, good = _staggered_newton(
                f_c,
                k_c,
                b_c,
                integrator,
                low_rank_support,
                j_c,
                z,
                base,
                t_i,
                hg,
                sc,
                m_inv,
                correction,
                args,
                f_consts,
                k_consts,
                b_consts,
                j_consts,
                running,
                None if known is None else known[i - 1],
            )
            zs.append(z)
            # k_i from the stage equation itself (no extra evaluation): k = (z - base) / (h gamma).
            # (Its tangent so too: from the linearisation, dk = J dz + ..., the stiff J multiplies
            # what is left of the tangent's iteration, and the tangents blew up to NaN.)
            ks.append((z - base) / (h * g))
            conv_all = conv_all & good
            if interior is None and 0.0 < float(tab.c[i - 1]) < 1.0:
                interior = (float(tab.c[i - 1]), z)
        u1 = z
        e = h * sum(float(tab.b_error[j]) * ks[j] for j in range(len(ks)))
        if integrator.filter_error:  # (I - h gamma J)^-1 e, with the step's iteration matrix
            e = _matvec_lanes_first(m_inv, e)
            if matrix is not None:
                # A kept M formed with a larger h gamma (h_m) divides a stiff component by
                # h_m gamma |lambda| instead of h gamma |lambda|: scaled back by h_m / h, the
                # estimate is at least the fresh one's in stiff and slow components alike.
                e = e * jnp.maximum(1.0, matrix[1] / hg)[None]
        return u1, e, conv_all, interior, matrix, jnp.stack(zs[:-1]) if len(zs) > 1 else None

    def initial_matrix(s: _Lanes):
        """What ``_Lanes.matrix`` starts as: None without matrix reuse; with it, the matrix for
        the first step's h, marked for a refresh (as if its Newton iteration had failed), so
        that every later one comes from the same code."""
        if integrator.matrix_reuse_factor is None:
            return None
        hg = s.h * float(_ESDIRK[integrator.method][0].a_diagonal[1])
        return (*kept_matrix(s, hg), jnp.zeros(s.h.shape, jnp.int32), jnp.ones(s.h.shape, bool))

    stages = rosenbrock_stages if integrator.method in _TABLEAUS else esdirk_stages
    return f_b, fj_b, kappa_b, stages, initial_matrix


def integrate_batch(
    rhs,
    args,
    u0,
    t0,
    sample_dt: float,
    n_samples: int,
    integrator: FusedSolver,
    *,
    rtol: float,
    atol: float,
    pcoeff: float = 0.2,
    icoeff: float = 0.4,
    h0=None,
    event=None,
    max_steps: int | None = None,
    low_rank_jacobian=None,
    low_rank_switches=None,
    linear_block=None,
    trace_steps: int = 0,
    record_steps: int = 0,
    low_rank_support=None,
    jacobian=None,
    low_rank_balance=None,
) -> BatchedSolution:
    """Integrate a batch of ODEs du/dt = rhs(t, u, args_b) from t0 and sample them.

    Differentiable in forward mode, or with ``integrator.differentiation == "reverse"`` in reverse
    mode (in ``u0``, ``args`` and whatever ``rhs`` closes over), as the module docstring says.

    Arguments:
        rhs: per-lane right-hand side ``rhs(t, u, args) -> du/dt`` on flat (scaled) states.
        args: per-lane arguments, every leaf with the batch as its leading axis.
        u0: initial states, shape (B, n); t0: start time [s] (scalar, may be traced).
        sample_dt, n_samples: the samples are at t0 + i sample_dt, i = 0..n_samples; the
            solve ends at t0 + n_samples sample_dt.
        rtol, atol, pcoeff, icoeff: tolerances (RMS norm) and controller coefficients, with
            the meaning they have in diffrax's ``PIDController``.
        h0: per-lane initial step sizes (B,), e.g. the ``h`` of a previous call.
        event: optional ``event(u, args) -> bool``; a lane stops with status 3 at the first
            accepted step where it is true.
        max_steps: loop iterations (step attempts of the slowest lane) before giving up;
            default ``integrator.max_steps``.
        low_rank_jacobian: optional ``low_rank_jacobian(u, args) -> (kappa, a, b)``, shapes
            (m,), (n, m), (n, m), such that d rhs/du = (a part that varies slowly) +
            a diag(kappa) b^T, where kappa may jump (slopes of switching laws, e.g. check
            valves). Each Newton iteration then uses M corrected, term by term by
            Sherman-Morrison, for kappa at the iterate against kappa at the step's start. The
            solution is the same (the iteration converges to the same stage values under the
            same test); only the iteration matrix changes, and it is held fixed under
            differentiation. Kvaerno methods only.
        low_rank_switches: optional ``low_rank_switches(u, args) -> (kappa, s)``, evaluated at
            every iteration: kappa alone, and the switching functions s (m,) of the laws (kappa_k's
            law changes where s_k crosses zero, s_k > 0 on the side where kappa_k is nonzero, and
            b_k = d s_k / du: for a check valve, its pressure drop). With
            ``integrator.cut_at_switches``, a Newton step that takes an s_k across zero is then
            cut short at the kink (:func:`_newton`), which keeps the iteration from cycling
            between the two sides; ``integrator.check_samples_at_switches`` uses them too.
            Default: ``(low_rank_jacobian(u, args)[0], None)``, no switches.
        low_rank_balance: optional ``low_rank_balance(c, g, args) -> q`` (m,): the flows q_k of
            the switching laws (those whose slopes are kappa_k, so that the rhs has the part
            a_k q_k(s_k)) at their balance with a linear compliance, q_k = law_k(c_k + g_k q_k),
            g_k <= 0 (for a check valve :func:`wecjax.pto.valve_balance`). With
            ``integrator.balance_at_switches`` and ``low_rank_switches``, each Newton iteration
            then lands each law on that balance (:func:`_balanced_update`) instead of following
            its tangent.
        low_rank_support: optional, static: for each column k of the low-rank term, the states
            (indices into u) in which a_k and b_k can be nonzero, e.g. ``((8, 11), (8, 12), (9, 11),
            (9, 12))`` for the compressible model's valves (``Compressible.low_rank_support``: each
            valve's flow enters two states, and its pressure drop depends on two). The
            correction's products with a and b then sum over those rows only (:func:`_low_rank_dot`),
            the same arithmetic without the zeros. Entries outside the support are ignored, so it
            must cover every nonzero. Default: dense.
        linear_block: optional :class:`wecjax.model.LinearBlock` of the (scaled) states (e.g.
            the radiation states of the compressible model): the Jacobian is then formed with
            tangents along the other states only, and the Newton (or Rosenbrock) matrix is
            inverted by blocks (:func:`block_inverse`). The same matrices up to rounding.
        jacobian: optional per-lane ``jacobian(t, u, args) -> d rhs / du`` (n, n), formed by hand
            (e.g. :meth:`wecjax.model.Compressible.jacobian` on the scaled states), which a step's
            start pass then takes instead of forward-mode tangents through the rhs
            (:func:`jacobian_pass`); it must be the rhs's Jacobian. Held fixed under
            differentiation, as the tangents' Jacobian is.
        trace_steps: keep the end time and state of each lane's first ``trace_steps`` accepted
            steps (``BatchedSolution.step_t``, ``step_u``); 0, the default, keeps none.
        record_steps: keep each lane's first ``record_steps`` accepted steps, what a replay of
            them needs (``BatchedSolution.record``: the start time, h and next sample index of
            each, shape (record_steps, B), its end state, (record_steps, B, n), which is the
            next step's start (the first step starts at u0), and its converged implicit stages
            before the last, (record_steps, B, S, n) with S = 2 for Kvaerno3, 3 for Kvaerno4,
            0 for the Rosenbrock methods); the reverse pass
            (``FusedSolver.differentiation="reverse"``) uses it. 0, the default, keeps none.
    """
    if jnp.ndim(u0) != 2:
        raise ValueError(f"u0 must have shape (batch, n_states), got {jnp.shape(u0)}")
    if not (n_samples >= 1 and sample_dt > 0 and rtol > 0 and atol > 0):
        raise ValueError("need n_samples >= 1 and positive sample_dt, rtol and atol")
    batch, n = u0.shape
    if integrator.differentiation == "reverse":
        if trace_steps or record_steps:
            raise ValueError("trace_steps and record_steps need FusedSolver(differentiation='forward')")
        return _reverse_integrate(
            rhs,
            args,
            u0,
            t0,
            sample_dt,
            n_samples,
            integrator,
            rtol=rtol,
            atol=atol,
            pcoeff=pcoeff,
            icoeff=icoeff,
            h0=h0,
            event=event,
            max_steps=max_steps,
            low_rank_jacobian=low_rank_jacobian,
            low_rank_switches=low_rank_switches,
            linear_block=linear_block,
            low_rank_support=low_rank_support,
            jacobian=jacobian,
            low_rank_balance=low_rank_balance,
        )
    if low_rank_jacobian is not None and not integrator.uses_newton:
        raise ValueError(f"low_rank_jacobian needs a Kvaerno method (it corrects Newton iterations), got {integrator.method!r}")
    k_max = integrator.max_samples_per_step
    t_end = t0 + n_samples * sample_dt
    h_max = (k_max - 1) * sample_dt * (1 - 1e-9)
    h_min = 1e-12 * n_samples * sample_dt
    order = float(integrator.order)
    dtype = u0.dtype
    sample_offsets = jnp.arange(k_max)[:, None]
    n_inner = _inner_stages(integrator)

    rtol_n, atol_n = _tolerances(integrator, rtol, atol, n)  # the error norm's, per state if asked
    f_b, fj_b, kappa_b, stages, initial_matrix = _step_functions(
        rhs,
        args,
        n,
        integrator,
        rtol,
        atol,
        low_rank_jacobian,
        low_rank_switches,
        linear_block,
        dtype,
        _check_support(low_rank_support, n),
        jacobian,
        low_rank_balance,
    )
    event_b = None if event is None else jax.vmap(event, in_axes=(1, 0))

    t_init = jnp.full((batch,), t0, dtype)
    u_init = u0.T
    f0, (dfdt0, jac0) = fj_b(t_init, u_init, args)
    h_init = jnp.full((batch,), integrator.first_step, dtype) if h0 is None else jnp.minimum(jnp.asarray(h0, dtype), h_max)
    h_init = jax.lax.stop_gradient(h_init)
    lanes = _Lanes(
        t=t_init,
        u=u_init,
        f=f0,
        dfdt=dfdt0,
        jac=jac0,
        h=h_init,
        inv_err_prev=jnp.ones((batch,), dtype),
        rejected_last=jnp.zeros((batch,), bool),
        next_sample=jnp.ones((batch,), jnp.int32),
        status=jnp.zeros((batch,), jnp.int32),
        num_steps=jnp.zeros((batch,), jnp.int32),
        num_rejected=jnp.zeros((batch,), jnp.int32),
    )
    lanes = eqx.tree_at(lambda s: s.matrix, lanes, initial_matrix(lanes), is_leaf=lambda x: x is None)
    # Samples never reached (after a failure or an event) stay NaN, so they cannot pass for data.
    buf = jnp.full((batch, n_samples + 1, n), jnp.nan, dtype).at[:, 0].set(u0)
    lane_index = jnp.arange(batch)[:, None]

    def step(s: _Lanes):
        running = s.status == _RUNNING
        remaining = t_end - s.t
        last = s.h >= remaining * (1 - 1e-12)
        h = jnp.where(last, remaining, s.h)
        h = jnp.where(running, h, 1.0)  # finished lanes compute on a harmless step
        u1, e, solved, interior, matrix, inner = stages(s, h, running)
        scale = atol_n + rtol_n * jnp.maximum(jnp.abs(s.u), jnp.abs(u1))
        err = jnp.sqrt(jnp.mean((e / scale) ** 2, axis=0))
        finite = jnp.isfinite(err) & jnp.all(jnp.isfinite(u1), axis=0) & solved
        t1 = jnp.where(last, t_end, s.t + h)
        u1 = jnp.where(finite, u1, s.u)
        # The next step's start values, which are also this step's end values for the dense output.
        if integrator.matrix_reuse_factor is None:
            f1, (dfdt1, jac1) = fj_b(t1, u1, args)
            good_end = jnp.all(jnp.isfinite(f1), axis=0) & jnp.all(jnp.isfinite(jac1), axis=(0, 1))
        else:
            # A kept matrix: the Jacobian is formed when a matrix is (esdirk_stages), so s.jac and
            # s.dfdt stay those of the solve's start, unused after it. (A non-finite Jacobian then
            # fails the Newton iteration of every attempt from that state, and the lane fails.)
            f1, dfdt1, jac1 = f_b(t1, u1, args), s.dfdt, s.jac
            good_end = jnp.all(jnp.isfinite(f1), axis=0)
        # The step's ends (4, n, B), from which `hermite` forms its samples.
        ends = jnp.stack([s.u, h * s.f, u1, h * f1])
        if integrator.check_samples_at_switches and interior is not None and kappa_b is not None:
            # A step across a switch: its interpolant must also match its interior stage.
            sw0, sw1 = kappa_b(s.u, args)[1], kappa_b(u1, args)[1]
            if sw0 is not None:
                switched = jnp.any((sw0 > 0) != (sw1 > 0), axis=0)
                c_mid, z_mid = interior
                mid = _hermite(jnp.full((1, 1, batch), c_mid, dtype), ends)[0]
                err_mid = jnp.sqrt(jnp.mean(((mid - z_mid) / scale) ** 2, axis=0))
                err = jnp.where(switched & finite, jnp.maximum(err, err_mid), err)
        accept = running & finite & (err <= 1.0) & good_end

        # Samples inside (t, t1]: cubic Hermite on (u0, f0, u1, f1); (K, B) then (K, n, B).
        idx, theta, inside = _sample_slots(t0, sample_dt, n_samples, k_max, s.next_sample, s.t, h, t1, accept)
        # Slots with nothing to write go to distinct out-of-range rows (dropped), so the indices
        # are unique, and the scatter's jvp is a plain scatter of the tangents (with repeated
        # indices JAX's jvp of a scatter costs several passes over the whole buffer per step).
        write = jnp.where(inside, idx, n_samples + 1 + sample_offsets)

        # Step size: diffrax's PID controller (pcoeff, icoeff; dcoeff = 0), same clipping.
        # The step sizes are held fixed under differentiation, as diffrax's controller does.
        inv_err = jax.lax.stop_gradient(jnp.where(finite, 1.0 / jnp.maximum(err, 1e-10), 0.0))
        fac = integrator.safety * inv_err ** ((pcoeff + icoeff) / order) * s.inv_err_prev ** (-pcoeff / order)
        fac = jnp.clip(
            fac, jnp.where(accept, integrator.factor_min_accepted, integrator.factor_min), jnp.where(accept, integrator.factor_max, integrator.safety)
        )
        fac = jnp.where(finite, fac, integrator.factor_min)
        # After a rejection, the next accepted step may not grow (Hairer & Wanner's RODAS rule).
        fac = jnp.where(accept & s.rejected_last, jnp.minimum(fac, 1.0), fac)
        h_new = jnp.minimum(h * fac, h_max)

        status = jnp.where(accept & (t1 >= t_end), DONE, s.status)
        if event_b is not None:
            status = jnp.where(accept & event_b(u1, args), EVENT, status)
        status = jnp.where(running & ~accept & (h_new < h_min), FAILED, status)
        pick = lambda new, old: jnp.where(accept, new, old)  # noqa: E731
        new = _Lanes(
            t=pick(t1, s.t),
            u=pick(u1, s.u),
            f=pick(f1, s.f),
            dfdt=pick(dfdt1, s.dfdt),
            jac=pick(jac1, s.jac),
            # A last, shortened step keeps the step size it would otherwise have taken.
            h=jnp.where(running, jnp.where(accept & last, jnp.maximum(h_new, s.h), h_new), s.h),
            inv_err_prev=jnp.where(accept, inv_err, s.inv_err_prev),
            rejected_last=jnp.where(running, ~accept, s.rejected_last),
            next_sample=s.next_sample + jnp.sum(inside, axis=0).astype(jnp.int32),
            status=status,
            num_steps=s.num_steps + running.astype(jnp.int32),
            num_rejected=s.num_rejected + (running & ~accept).astype(jnp.int32),
            # the matrix in use, kept whether the step is accepted or not, and whether its Newton failed
            matrix=None if matrix is None else (*matrix, running & ~solved),
        )
        inner = jnp.zeros((n_inner, n, batch), dtype) if inner is None else inner
        return new, (theta, ends), write, (accept, s.t, h, s.next_sample, inner)

    budget = integrator.max_steps if max_steps is None else max_steps

    def cond(carry):
        lanes, _, it = carry[:3]
        return jnp.any(lanes.status == _RUNNING) & (it < budget)

    def write_samples(buf, vals, write):
        return buf.at[lane_index, write.T].set(jnp.transpose(vals, (2, 0, 1)), mode="drop", unique_indices=True)

    group = 0 if trace_steps else integrator.steps_per_write  # a trace records step by step

    def put_record(rec, lanes, accepted, t, h, nxt, inner, u):
        """The accepted attempts among (G, B) ones (with u (G, n, B) their end states, inner
        (G, S, n, B) their inner stages) into the record, each lane at its count of accepted steps."""
        count = (lanes.num_steps - lanes.num_rejected)[None] + jnp.cumsum(accepted, axis=0) - 1
        slot = jnp.where(accepted, count, record_steps)
        at = lambda a, x: a.at[slot, lane_index[:, 0][None]].set(x, mode="drop")  # noqa: E731
        return (at(rec[0], t), at(rec[1], h), at(rec[2], nxt), at(rec[3], jnp.swapaxes(u, 1, 2)), at(rec[4], jnp.transpose(inner, (0, 3, 1, 2))))

    def body(carry):
        lanes, buf, it, trace, rec = carry
        if not group:
            new, (theta, ends), write, (acc, t_a, h_a, nxt_a, z_a) = step(lanes)
            if record_steps:
                rec = put_record(rec, lanes, acc[None], t_a[None], h_a[None], nxt_a[None], z_a[None], ends[2][None])
            buf = write_samples(buf, _hermite(theta, ends), write)
            it = it + 1
        else:
            # `group` step attempts in an inner loop without a scatter (the ends of their steps and
            # their sample positions are kept in small buffers by dynamic_update_slice), then the
            # samples of all of them at once and one scatter: a loop body free of scatters can be
            # compiled by XLA's CPU backend as one kernel (the small-while-loop hoisting), and the
            # samples are formed outside it by a few wide loops over the whole group (under
            # forward mode, with 7 tangents, forming them step by step inside the loop cost more
            # than a quarter of a design gradient).
            drop = n_samples + 1 + jnp.arange(group * k_max).reshape(group, k_max, 1)
            init = (
                lanes,
                jnp.zeros((), jnp.int32),
                it,
                jnp.zeros((group, k_max, 1, batch), dtype),
                jnp.zeros((group, 4, n, batch), dtype),
                jnp.broadcast_to(drop, (group, k_max, batch)).astype(jnp.int32),
                # the attempts' (accepted, t, h, next sample, inner stages) for the record
                (
                    jnp.zeros((group, batch), bool),
                    jnp.zeros((group, batch), dtype),
                    jnp.ones((group, batch), dtype),
                    jnp.zeros((group, batch), jnp.int32),
                    jnp.zeros((group, n_inner, n, batch), dtype),
                )
                if record_steps
                else None,
            )

            def inner_cond(c):
                s, j, i = c[:3]
                return (j < group) & jnp.any(s.status == _RUNNING) & (i < budget)

            def inner_body(c):
                s, j, i, thetas, ends, ws, attempts = c
                s_new, (theta, e), w, attempt = step(s)
                w = jnp.where(w <= n_samples, w, drop[j])
                put = lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x, j, 0)  # noqa: E731
                if attempts is not None:
                    attempts = tuple(put(a, x) for a, x in zip(attempts, attempt))
                return s_new, j + 1, i + 1, put(thetas, theta), put(ends, e), put(ws, w.astype(jnp.int32)), attempts

            new, _, it, thetas, ends, ws, attempts = jax.lax.while_loop(inner_cond, inner_body, init)
            if record_steps:
                # attempts past the loop's exit keep accepted = False (the buffers start so)
                rec = put_record(rec, lanes, *attempts, ends[:, 2])
            vals = _hermite(thetas, ends)
            buf = write_samples(buf, vals.reshape(group * k_max, n, batch), ws.reshape(group * k_max, batch))
        if trace_steps:
            # Accepted steps are those whose time moved; each lane writes at its count of them.
            moved = new.t != lanes.t
            slot = jnp.where(moved, lanes.num_steps - lanes.num_rejected, trace_steps)
            trace = (trace[0].at[lane_index[:, 0], slot].set(new.t, mode="drop"), trace[1].at[lane_index[:, 0], slot].set(new.u.T, mode="drop"))
        return new, buf, it, trace, rec

    trace = (jnp.full((batch, trace_steps), jnp.nan, dtype), jnp.full((batch, trace_steps, n), jnp.nan, dtype)) if trace_steps else None
    rec = (
        (
            jnp.zeros((record_steps, batch), dtype),
            jnp.ones((record_steps, batch), dtype),
            jnp.zeros((record_steps, batch), jnp.int32),
            jnp.zeros((record_steps, batch, n), dtype),
            jnp.zeros((record_steps, batch, n_inner, n), dtype),
        )
        if record_steps
        else None
    )
    lanes, buf, _, trace, rec = jax.lax.while_loop(cond, body, (lanes, buf, jnp.zeros((), jnp.int32), trace, rec))
    status = jnp.where(lanes.status == _RUNNING, FAILED, lanes.status)
    step_t, step_u = trace if trace_steps else (None, None)
    return BatchedSolution(
        ys=buf, status=status, num_steps=lanes.num_steps, num_rejected=lanes.num_rejected, h=lanes.h, step_t=step_t, step_u=step_u, record=rec
    )


# ---------------------------------------------------------------------------------------------
# Reverse mode: a discrete adjoint over the recorded accepted steps.


# Accepted steps recorded per lane beyond reverse_record_per_sample x samples (the start-up from
# first_step, short solves).
_RECORD_EXTRA = 4096


class _ReverseStatic(NamedTuple):
    """What the reverse-mode solve holds fixed: the closure-converted functions (their hoisted
    arrays are explicit arguments of :func:`_reverse_solve`) and the settings."""

    rhs: object
    event: object
    low_rank_jacobian: object
    low_rank_switches: object
    linear_block: object  # a LinearBlock with columns=None, or None
    sample_dt: float
    n_samples: int
    integrator: FusedSolver
    rtol: float
    atol: float
    pcoeff: float
    icoeff: float
    max_steps: int | None
    record_steps: int
    low_rank_support: tuple | None
    jacobian: object
    low_rank_balance: object


def _bind(static: _ReverseStatic, rhs_k, hooks_k, cols):
    """The functions of ``static`` with their hoisted arrays put back: (rhs, (event, low-rank
    Jacobian, switches, hand-formed Jacobian, balance), linear block), ``hooks_k`` the hooks'
    arrays in that order."""

    def with_consts(fn, consts):
        return None if fn is None else (lambda *xs: fn(*xs, *consts))

    block = None if static.linear_block is None else static.linear_block._replace(columns=cols)
    hooks = (static.event, static.low_rank_jacobian, static.low_rank_switches, static.jacobian, static.low_rank_balance)
    return with_consts(static.rhs, rhs_k), tuple(map(with_consts, hooks, hooks_k)), block


def _forward_solve(static: _ReverseStatic, u0, t0, h0, rhs_k, args, hooks_k, cols, record_steps: int):
    rhs, (event, lr, sw, jac, bl), block = _bind(static, rhs_k, hooks_k, cols)
    forward = dataclasses.replace(static.integrator, differentiation="forward")
    return integrate_batch(
        rhs,
        args,
        u0,
        t0,
        static.sample_dt,
        static.n_samples,
        forward,
        rtol=static.rtol,
        atol=static.atol,
        pcoeff=static.pcoeff,
        icoeff=static.icoeff,
        h0=h0,
        event=event,
        max_steps=static.max_steps,
        low_rank_jacobian=lr,
        low_rank_switches=sw,
        linear_block=block,
        record_steps=record_steps,
        low_rank_support=static.low_rank_support,
        jacobian=jac,
        low_rank_balance=bl,
    )


def _outputs(sol: BatchedSolution):
    return sol.ys, sol.status, sol.num_steps, sol.num_rejected, sol.h


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _reverse_solve(static, u0, t0, h0, rhs_k, args, hooks_k, cols):
    """:func:`integrate_batch` as a function of arrays only, with a custom VJP: the forward pass
    records every accepted step (its start and end), and the backward pass replays the steps in reverse,
    differentiating each (:func:`_reverse_bwd`)."""
    return _outputs(_forward_solve(static, u0, t0, h0, rhs_k, args, hooks_k, cols, 0))


def _reverse_fwd(static, u0, t0, h0, rhs_k, args, hooks_k, cols):
    value = lambda tree: jax.tree_util.tree_map(lambda p: p.value, tree)  # noqa: E731
    perturbed = lambda tree: any(p.perturbed for p in jax.tree_util.tree_leaves(tree))  # noqa: E731
    vals = [value(x) for x in (u0, t0, h0, rhs_k, args, hooks_k, cols)]
    sol = _forward_solve(static, *vals, static.record_steps)
    # which of (u0, rhs_k, args) need cotangents, as pytree structure (residuals are arrays only)
    need = tuple(() if perturbed(x) else None for x in (u0, rhs_k, args))
    return _outputs(sol), (vals, sol.record, sol.num_steps - sol.num_rejected, need)


def _zero_cotangent(x):
    x = jnp.asarray(x)
    return jnp.zeros_like(x) if jnp.issubdtype(x.dtype, jnp.inexact) else np.zeros(x.shape, jax.dtypes.float0)


def _reverse_bwd(static: _ReverseStatic, res, cts):
    """The discrete adjoint. With lam the cotangent of a lane's state at the end of its current
    step, for its accepted steps from the last to the first: replay the step from its recorded
    start (same h, the Newton matrix from the start's Jacobian, the recorded stages: the last
    is the recorded end, Kvaerno's methods being stiffly accurate, so no Newton iterations), take
    the VJP of (step end, the samples it wrote) on (lam, the samples' cotangents), and carry
    lam to the step's start and the rest to the arrays the rhs closes over. Each stage's
    cotangent goes through its staggered iterations linearised at the recorded stage, as forward
    mode's tangent is at the converged one. The step sizes and
    iteration matrices are held fixed, as under forward mode, so this is the transpose of the
    forward-mode tangent map (an implicit stage's cotangent by the transpose of its staggered
    iterations, :func:`_staggered_newton`)."""
    (u0, t0, h0, rhs_k, args, hooks_k, cols), (rec_t, rec_h, rec_next, rec_u, rec_z), count, need = res
    ys_bar = cts[0]
    batch, n = u0.shape
    dtype = u0.dtype
    integ = static.integrator
    if isinstance(ys_bar, jax.custom_derivatives.SymbolicZero):
        ys_bar = jnp.zeros((batch, static.n_samples + 1, n), dtype)
    _, (_, lr, sw, jac, bl), block = _bind(static, rhs_k, hooks_k, cols)
    k_max = integ.max_samples_per_step
    lanes_idx = jnp.arange(batch)
    t_end = t0 + static.n_samples * static.sample_dt
    want_u0, want_k, want_args = (x is not None for x in need)
    cap = static.record_steps

    def replay(u, rk, a, t, h, nxt, active, known):
        rhs = lambda tt, uu, aa: static.rhs(tt, uu, aa, *rk)  # noqa: E731
        f_b, fj_b, _, stages, _ = _step_functions(rhs, a, n, integ, static.rtol, static.atol, lr, sw, block, dtype, static.low_rank_support, jac, bl)
        f0 = f_b(t, u, a)
        _, (dfdt0, jac0) = fj_b(t, jax.lax.stop_gradient(u), a)
        zeros = jnp.zeros((batch,), dtype)
        s = _Lanes(
            t=t, u=u, f=f0, dfdt=dfdt0, jac=jac0, h=h, inv_err_prev=zeros, rejected_last=zeros, next_sample=nxt, status=nxt, num_steps=nxt, num_rejected=nxt
        )
        u1 = stages(s, h, active, known)[0]
        last = h >= (t_end - t) * (1 - 1e-12)
        t1 = jnp.where(last, t_end, t + h)
        f1 = f_b(t1, u1, a)
        ends = jnp.stack([u, h * f0, u1, h * f1])
        idx, theta, inside = _sample_slots(t0, static.sample_dt, static.n_samples, k_max, nxt, t, h, t1, active)
        return (u1, _hermite(theta, ends)), (idx, inside)

    # A lane past its first step (in reverse) or without steps replays a harmless step from the
    # solve's start, with zero cotangents.
    u_safe = u0.T
    h_safe = jnp.full((batch,), integ.first_step, dtype)

    def body(c):
        k, lam, rk_bar, a_bar = c
        active = k < count
        t = jnp.where(active, rec_t[k], t0)
        h = jnp.where(active, rec_h[k], h_safe)
        nxt = jnp.where(active, rec_next[k], 1)
        # The record holds each step's end; its start is the end of the step before (u0 for the first).
        u = jnp.where((active & (k > 0))[None], rec_u[jnp.maximum(k - 1, 0)].T, u_safe)
        end = jnp.where(active[None], rec_u[k].T, u_safe)
        inner = jnp.where(active[None, None], jnp.transpose(rec_z[k], (1, 2, 0)), u_safe[None])  # (S, n, B)
        known = (*(inner[j] for j in range(inner.shape[0])), end)
        primals = [u] + ([rhs_k] if want_k else []) + ([args] if want_args else [])

        def fn(*xs):
            xs = list(xs)
            uu = xs.pop(0)
            rk = xs.pop(0) if want_k else rhs_k
            a = xs.pop(0) if want_args else args
            return replay(uu, rk, a, t, h, nxt, active, known)

        (u1, smp), vjp_fn, (idx, inside) = jax.vjp(fn, *primals, has_aux=True)
        got = ys_bar[lanes_idx[None], jnp.minimum(idx, static.n_samples)]  # (K, B, n)
        smp_bar = jnp.where(inside[:, None], jnp.swapaxes(got, 1, 2), 0.0)
        bars = list(vjp_fn((jnp.where(active[None], lam, 0.0), smp_bar)))
        u_bar = bars.pop(0)
        lam = jnp.where(active[None], u_bar, lam)
        if want_k:
            rk_bar = jax.tree_util.tree_map(jnp.add, rk_bar, bars.pop(0))
        if want_args:
            a_bar = jax.tree_util.tree_map(jnp.add, a_bar, bars.pop(0))
        return k - 1, lam, rk_bar, a_bar

    zeros_like = lambda tree: jax.tree_util.tree_map(jnp.zeros_like, tree)  # noqa: E731
    init = (jnp.minimum(jnp.max(count), cap) - 1, jnp.zeros((n, batch), dtype), zeros_like(rhs_k) if want_k else None, zeros_like(args) if want_args else None)
    _, lam, rk_bar, a_bar = jax.lax.while_loop(lambda c: c[0] >= 0, body, init)
    # More accepted steps than the record holds: the gradient is unknown, and says so.
    poison = jnp.where(jnp.any(count > cap), jnp.nan, 0.0)
    u0_bar = (lam.T + ys_bar[:, 0] + poison) if want_u0 else _zero_cotangent(u0)
    rk_bar = jax.tree_util.tree_map(lambda x: x + poison, rk_bar) if want_k else jax.tree_util.tree_map(_zero_cotangent, rhs_k)
    a_bar = jax.tree_util.tree_map(lambda x: x + poison, a_bar) if want_args else jax.tree_util.tree_map(_zero_cotangent, args)
    zero = lambda tree: jax.tree_util.tree_map(_zero_cotangent, tree)  # noqa: E731
    return u0_bar, zero(t0), zero(h0), rk_bar, a_bar, zero(hooks_k), zero(cols)


_reverse_solve.defvjp(_reverse_fwd, _reverse_bwd, symbolic_zeros=True)


def _reverse_integrate(
    rhs,
    args,
    u0,
    t0,
    sample_dt,
    n_samples,
    integrator,
    *,
    rtol,
    atol,
    pcoeff,
    icoeff,
    h0,
    event,
    max_steps,
    low_rank_jacobian,
    low_rank_switches,
    linear_block,
    low_rank_support,
    jacobian=None,
    low_rank_balance=None,
) -> BatchedSolution:
    """:func:`integrate_batch` differentiable in reverse mode (``FusedSolver.differentiation="reverse"``)."""
    batch, n = u0.shape
    dtype = u0.dtype
    lane = jax.tree_util.tree_map(lambda a: a[0], args)
    t_ex, u_ex = jnp.zeros((), dtype), u0[0]
    rhs_c, rhs_k = jax.closure_convert(rhs, t_ex, u_ex, lane)

    def convert(fn):
        return (None, []) if fn is None else jax.closure_convert(fn, u_ex, lane)

    ev_c, ev_k = convert(event)
    lr_c, lr_k = convert(low_rank_jacobian)
    sw_c, sw_k = convert(low_rank_switches)
    jac_c, jac_k = (None, []) if jacobian is None else jax.closure_convert(jacobian, t_ex, u_ex, lane)
    bl_c, bl_k = None, []
    if low_rank_balance is not None and low_rank_switches is not None and integrator.balance_at_switches:
        drops = jnp.zeros(jax.eval_shape(low_rank_switches, u_ex, lane)[1].shape, dtype)
        bl_c, bl_k = jax.closure_convert(low_rank_balance, drops, drops, lane)
    cols = None if linear_block is None else jnp.asarray(linear_block.columns, dtype)
    cap = int(np.ceil(integrator.reverse_record_per_sample * n_samples)) + _RECORD_EXTRA
    static = _ReverseStatic(
        rhs_c,
        ev_c,
        lr_c,
        sw_c,
        None if linear_block is None else linear_block._replace(columns=None),
        float(sample_dt),
        int(n_samples),
        integrator,
        float(rtol),
        float(atol),
        float(pcoeff),
        float(icoeff),
        max_steps,
        cap,
        _check_support(low_rank_support, n),
        jac_c,
        bl_c,
    )
    h0 = jnp.full((batch,), integrator.first_step, dtype) if h0 is None else jnp.asarray(h0, dtype)
    ys, status, num_steps, num_rejected, h = _reverse_solve(static, u0, jnp.asarray(t0, dtype), h0, rhs_k, args, (ev_k, lr_k, sw_k, jac_k, bl_k), cols)
    return BatchedSolution(ys=ys, status=status, num_steps=num_steps, num_rejected=num_rejected, h=h)
