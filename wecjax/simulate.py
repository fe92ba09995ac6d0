"""Time integration: one jitted diffrax solve of one model for one sea realization.

``jax.vmap`` over excitations (built from split PRNG keys) gives an ensemble; ``jax.jit``
and ``jax.grad`` go through it (reverse mode along the steps the solve took:
:class:`wecjax.adjoint.ReplayAdjoint`).

The solver works in scaled states y / model.state_scale(params) (pressures in MPa, oil
volumes in litres, ...), so one rtol/atol means the same for every state. The default is
diffrax's Kvaerno3 (ESDIRK, L-stable, embedded error estimate) under a PID step-size
controller with (pcoeff, icoeff) = (0.2, 0.4), which rejected fewer steps than the integral
controller on this problem's valve kinks (SPEC section 7). Kvaerno3 beat Kvaerno5 here: the
right-hand side is only continuous (valve and stick-slip kinks), so the higher order buys
little: Kvaerno3 took fewer steps, rejected fewer and did not stall where Kvaerno5 did (an
incompressible realization under vmap spent 184k rejected steps at t = 1318 s).

A solve never returns garbage silently: ``Solution.result`` holds a :class:`SimulationResult`
code per realization, saved states after a failure are ``inf`` (diffrax's convention), and
:meth:`Solution.raise_for_status` turns failures into a :class:`SimulationError` with the
reason and the failing realizations.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import pto
from .adjoint import ReplayAdjoint, replay_solver, replayed_solve
from .model import AbstractModel, Compressible
from .params import WEC, Body, traced_floats, validate
from .results import SimulationResult
from .waves import ExcitationHistory, SeaState, excitation_history, realize

__all__ = ["SimulationResult", "SimulationError", "Solution", "simulate", "sea_excitation", "check_float64"]


class SimulationError(RuntimeError):
    """A solve failed; the message says why and which realizations."""


def check_float64() -> None:
    """Raise if JAX is not in float64 mode (pressures ~1e7 Pa and flows ~1e-3 m^3/s need it)."""
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError(
            "wecjax needs float64: call jax.config.update('jax_enable_x64', True) at start-up "
            "(or set the environment variable JAX_ENABLE_X64=1) before using it"
        )


class Solution(eqx.Module):
    """A trajectory. Leading axes are the ensemble's when vmapped.

    Attributes:
        ts: save times [s], shape (n_t,).
        ys: states in SI units, shape (n_t, n_states); ``inf`` after a failure.
        result: :class:`SimulationResult` code (int).
        num_steps, num_accepted_steps, num_rejected_steps: the solver's step counts.
        state_names: names of the state columns (static).
    """

    ts: jax.Array
    ys: jax.Array
    result: jax.Array
    num_steps: jax.Array
    num_accepted_steps: jax.Array
    num_rejected_steps: jax.Array
    state_names: tuple[str, ...] = eqx.field(static=True)

    def state(self, name: str) -> jax.Array:
        """One state's time series, e.g. ``sol.state("X")``."""
        try:
            i = self.state_names.index(name)
        except ValueError:
            raise KeyError(f"no state {name!r}; states are {self.state_names}") from None
        return self.ys[..., i]

    @property
    def ok(self) -> jax.Array:
        return self.result == SimulationResult.SUCCESSFUL

    def raise_for_status(self) -> "Solution":
        """Raise :class:`SimulationError` if any realization failed; else return self."""
        codes = np.atleast_1d(np.asarray(self.result))
        bad = np.flatnonzero(codes != SimulationResult.SUCCESSFUL)
        if bad.size:
            reasons = sorted({SimulationResult(int(c)).message for c in codes[bad]})
            which = "" if codes.size == 1 else f" (realizations {bad.tolist()[:20]}{'...' if bad.size > 20 else ''})"
            ys = np.asarray(self.ys).reshape(codes.size, *np.shape(self.ys)[-2:])[bad[0]]
            ts = np.asarray(self.ts).reshape(-1, np.shape(self.ts)[-1])[0]
            finite = np.all(np.isfinite(ys), axis=-1)
            reached = f"; the last finite saved state is at t = {ts[finite][-1]:.6g} s" if finite.any() else ""
            steps = int(np.atleast_1d(np.asarray(self.num_steps))[bad[0]])
            raise SimulationError(f"simulation failed{which}: " + "; ".join(reasons) + f"{reached} after {steps} steps")
        return self


def sea_excitation(
    key: jax.Array,
    sea: SeaState,
    body: Body,
    t1: float,
    *,
    t0: float = 0.0,
    dt: float = 0.1,
    scheme: str = "paper",
    n_harmonics: int = 225,
    omega_min: float = 0.25,
    omega_max: float = 2.5,
) -> ExcitationHistory:
    """Excitation history on [t0, t1] for one realization of ``sea`` drawn with ``key``.

    ``jax.vmap(sea_excitation, in_axes=(0, None, None, None))(keys, sea, body, t1)`` gives an
    ensemble. See :mod:`wecjax.waves` for the schemes and the interpolation.
    """
    waves = realize(key, sea, n_harmonics=n_harmonics, omega_min=omega_min, omega_max=omega_max, scheme=scheme)
    return excitation_history(waves, body.excitation_omega, body.excitation_gain, t1, t0=t0, dt=dt)


def _cylinder_end_reached(t, y, args, **kwargs):
    params, _ = args
    va, vb = pto.chamber_volumes(y[0], params.cylinder)
    va0, vb0 = params.cylinder.chamber_volumes_at_rest
    return (va < 0.01 * va0) | (vb < 0.01 * vb0)


@eqx.filter_jit
def _scaled_rhs(model, t, u, args, scale):
    """``model.rhs`` on the scaled states u = y / scale, as the solvers integrate them. Jitted, so
    that its many calls in a solver's step, Newton iteration and Jacobian are traced once and JAX
    transforms (vmap, linearize, transpose) that one trace; XLA inlines it, so the compiled
    arithmetic is the same and the tracing is shorter."""
    return model.rhs(t, u * scale, args) / scale


def _diffeqsolve(diff, arrays, controller, adjoint, record, replay=None, *, model, solver, max_steps, check_end):
    """The diffrax solve itself: ``(ys, result, stats), recorded, ok``. ``record``: also return
    the accepted steps as ``recorded = (step ends, scaled states at their starts)``, padded with
    inf (else None). ``replay``: such recorded states, to start each step from
    (:func:`wecjax.adjoint.replay_solver`; with the replaying controller)."""
    params, excitation, y0 = diff
    (ts,) = arrays
    if replay is not None:
        solver = replay_solver(solver, replay)
    scale = model.state_scale(params)

    def scaled_rhs(t, u, args):
        return _scaled_rhs(model, t, u, args, scale)

    def end_event(t, u, args, **kwargs):
        return _cylinder_end_reached(t, u * scale, args)

    saveat = diffrax.SaveAt(ts=ts)
    if record:
        saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t0=True, steps=True)])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(scaled_rhs),
        solver,
        t0=ts[0],
        t1=ts[-1],
        dt0=None,
        y0=y0 / scale,
        args=(params, excitation),
        saveat=saveat,
        stepsize_controller=controller,
        adjoint=adjoint,
        event=diffrax.Event(end_event) if check_end else None,
        max_steps=max_steps,
        throw=False,
    )
    ys, recorded = (sol.ys[0], (sol.ts[1][1:], sol.ys[1])) if record else (sol.ys, None)
    ys = ys * scale
    finite = jnp.all(jnp.isfinite(ys))
    result = jnp.where(
        sol.result == diffrax.RESULTS.successful,
        jnp.where(finite, SimulationResult.SUCCESSFUL, SimulationResult.NONFINITE),
        jnp.where(
            sol.result == diffrax.RESULTS.event_occurred,
            SimulationResult.PISTON_AT_CYLINDER_END,
            SimulationResult.SOLVER_FAILED,
        ),
    ).astype(jnp.int32)
    return (ys, result, sol.stats), recorded, sol.result == diffrax.RESULTS.successful


@eqx.filter_jit
def _solve(model, params, excitation, y0, ts, solver, controller, adjoint, max_steps, check_end):
    ts = eqx.error_if(ts, ts[-1] > excitation.t1 + 1e-9 * jnp.abs(excitation.t1), "t1 is beyond the excitation history's end")
    ts = eqx.error_if(ts, ts[0] < excitation.t0 - 1e-9, "t0 is before the excitation history's start")
    solve = eqx.Partial(_diffeqsolve, model=model, solver=solver, max_steps=max_steps, check_end=check_end)
    diff = (params, excitation, y0)
    if isinstance(adjoint, ReplayAdjoint):
        return replayed_solve(diff, (ts,), solve, controller, adjoint)
    out, _, _ = solve(diff, (ts,), controller, adjoint, False)
    return out


def simulate(
    params: WEC,
    excitation: ExcitationHistory,
    *,
    t1: float,
    t0: float = 0.0,
    save_dt: float = 0.05,
    model: AbstractModel = Compressible(),
    y0: jax.Array | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-6,
    solver: diffrax.AbstractSolver | None = None,
    pcoeff: float = 0.2,
    icoeff: float = 0.4,
    dtmax: float | None = None,
    max_steps: int | None = None,
    adjoint: diffrax.AbstractAdjoint | None = None,
) -> Solution:
    """Integrate ``model`` from ``t0`` to ``t1`` [s] under ``excitation``; save every ``save_dt`` [s].

    Arguments:
        params: the machine (validated here when its values are concrete).
        excitation: F_exc(t), e.g. from :func:`sea_excitation`; must cover [t0, t1].
        model: :class:`~wecjax.model.Compressible` (default), ``Incompressible`` or ``LinearDamper``.
        y0: initial state (SI); default ``model.initial_state(params)``.
        rtol, atol: tolerances on the scaled states (see the module docstring).
        solver: a diffrax solver; default ``diffrax.Kvaerno3()``. :func:`wecjax.solvers.kvaerno3`
            rejects fewer steps: faster for one solve at a time, about as fast under ``vmap``;
            :func:`wecjax.solvers.kvaerno3_gauss_jordan` takes the default's steps, faster under ``vmap``.
        pcoeff, icoeff, dtmax: PID step-size controller settings.
        max_steps: step budget; default 1000 per simulated second plus 4096 (the reference case
            takes 200-300 per second; a rare realization has taken 6x that under vmap).
        adjoint: :class:`~wecjax.adjoint.ReplayAdjoint` (default: reverse mode along the steps
            the solve took; see :mod:`wecjax.adjoint` for why not diffrax's default) or any
            diffrax adjoint, e.g. ``diffrax.ForwardMode()`` for ``jax.jvp``/``jax.jacfwd``.
            Under ``jax.grad`` the default records ``max_steps`` states per solve (8 (n + 1)
            bytes each: 112 MB for the default budget of a 1000 s compressible solve), so for
            long solves lower ``max_steps`` or use the streaming statistics
            (:mod:`wecjax.montecarlo`), which record one 50 s chunk at a time.

    Returns a :class:`Solution`; check ``result`` or call ``raise_for_status()``.
    """
    check_float64()
    for name, value in (("t0", t0), ("t1", t1), ("save_dt", save_dt), ("rtol", rtol), ("atol", atol)):
        if not isinstance(value, (int, float)) or not np.isfinite(value):
            raise ValueError(f"{name} must be a finite Python number, got {value!r}")
    if not t1 > t0:
        raise ValueError(f"t1 ({t1}) must be greater than t0 ({t0})")
    if save_dt <= 0 or rtol <= 0 or atol <= 0:
        raise ValueError("save_dt, rtol and atol must be positive")
    if not isinstance(model, AbstractModel):
        raise TypeError(f"model must be a wecjax model (Compressible, Incompressible, LinearDamper), got {model!r}")
    validate(params)
    n_save = int(np.floor((t1 - t0) / save_dt + 1e-9)) + 1
    ts = t0 + save_dt * np.arange(n_save, dtype=np.float64)
    if ts[-1] < t1 - 1e-12:
        ts = np.append(ts, t1)
    ts = jnp.asarray(ts)
    if y0 is None:
        y0 = model.initial_state(params)
    y0 = jnp.asarray(y0, dtype=jnp.float64)
    n_states = len(model.state_names(params))
    if y0.shape != (n_states,):
        raise ValueError(f"y0 must have shape ({n_states},) for the {model.name} model, got {y0.shape}")
    if max_steps is None:
        max_steps = int(1000 * (t1 - t0)) + 4096
    controller = diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff, dtmax=dtmax)
    ys, result, stats = _solve(
        model,
        traced_floats(params),  # one compile for every machine of the same shape
        excitation,
        y0,
        ts,
        diffrax.Kvaerno3() if solver is None else solver,
        controller,
        ReplayAdjoint() if adjoint is None else adjoint,
        max_steps,
        model.name != "linear",
    )
    return Solution(
        ts=ts,
        ys=ys,
        result=result,
        num_steps=stats["num_steps"],
        num_accepted_steps=stats["num_accepted_steps"],
        num_rejected_steps=stats["num_rejected_steps"],
        state_names=model.state_names(params),
    )
