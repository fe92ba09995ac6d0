"""Streaming wear statistics and Monte Carlo over sea realizations.

:func:`wear_statistics` integrates one realization chunk by chunk (``lax.scan`` over chunks of
``chunk`` seconds, one diffrax solve each, state carried across), tabulates the excitation of
each chunk from the wave components inside the scan, samples the solution every
``sample_dt`` and folds the samples into running sums (:class:`WearSums`). Nothing of size
proportional to the simulated duration is ever held, so memory depends on the chunk length,
not on the record length. ``jax.vmap`` over wave components gives an ensemble.

With ``solver=wecjax.fused.FusedSolver()`` (:func:`ensemble_statistics`), the whole ensemble
is instead integrated by fused batched solves (:mod:`wecjax.fused`), each spanning several
chunks (``FusedSolver.batching.solve_length``, default 300 s, so the lanes wait for the slowest one only
at the end of a solve), and the same fold (:func:`_fold_chunk`) runs lane by lane on each
chunk's samples: several times faster, and differentiable in forward mode (``jax.jvp``/``jax.jacfwd``)
or, with ``FusedSolver(differentiation=Reverse())``, in reverse mode (:mod:`wecjax.fused`'s
discrete adjoint); :func:`wecjax.design.value_and_grad` picks the one the solver asks for.

:func:`monte_carlo` turns per-realization sums into rates (crossing rate kappa(X), mean sealed
pressure at crossings P_bar(X), bore wear rate, ring wear rate, velocity reversal rate,
power) with ensemble means, standard deviations and Student-t confidence intervals.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import blocked as blocked_periods, crossings, spectra, wear
from .model import AbstractModel, Compressible
from .params import WEC, traced_floats
from . import fused
from .adjoint import ReplayAdjoint
from .fused import FusedSolver, LowRank, Structure
from .simulate import SimulationResult, _cylinder_end_reached, _scaled_rhs, _solve
from .waves import WaveComponents, excitation_history

__all__ = [
    "StreamSettings",
    "WearSums",
    "wear_statistics",
    "ensemble_statistics",
    "sharded_ensemble_statistics",
    "monte_carlo",
    "confidence_interval",
    "paired_ratio",
    "band_ratio",
    "default_levels",
    "sums_to_arrays",
    "sums_from_arrays",
    "scaled_structure",
]


def default_levels(params: WEC, spacing: float = 0.05):
    """Bore levels [m] every ``spacing`` inside the end stops, symmetric about 0, with X = 0."""
    x_end = float(params.end_stop.x_end)
    k = int(np.floor(x_end / spacing))
    return np.arange(-k, k + 1) * spacing


class StreamSettings(eqx.Module):
    """How a long record is integrated and sampled (all static).

    Attributes:
        duration: simulated time [s] (paper: 1500).
        t_start: statistics start here [s] (paper: 500), after the start-up transient.
        chunk: length of one solve and one spectral segment [s]; duration/chunk must be whole.
        sample_dt: sampling interval for crossing counts [s] (see :mod:`wecjax.crossings`).
        soft_width: smoothing width of the soft counts [m]; None skips them.
        soft_velocity_width: smoothing width of the soft velocity zero crossings [m/s].
        reversal_threshold: |V| below this [m/s] does not count as a sign (the incompressible
            model's stuck V ~ 1e-9 m/s must not count as reversals).
        rtol, atol: solver tolerances on the scaled states.
        pcoeff, icoeff: the PID step-size controller's coefficients (icoeff 1, pcoeff 0 is
            the classical integral controller).
        max_steps_per_chunk: step budget of one chunk's solve.
    """

    duration: float = eqx.field(static=True, default=1500.0)
    t_start: float = eqx.field(static=True, default=500.0)
    chunk: float = eqx.field(static=True, default=50.0)
    sample_dt: float = eqx.field(static=True, default=0.01)
    soft_width: float | None = eqx.field(static=True, default=0.01)
    soft_velocity_width: float = eqx.field(static=True, default=1e-3)
    reversal_threshold: float = eqx.field(static=True, default=1e-5)
    rtol: float = eqx.field(static=True, default=1e-6)
    atol: float = eqx.field(static=True, default=1e-6)
    pcoeff: float = eqx.field(static=True, default=0.2)
    icoeff: float = eqx.field(static=True, default=0.4)
    max_steps_per_chunk: int = eqx.field(static=True, default=100_000)

    def __check_init__(self):
        n = self.duration / self.chunk
        if abs(n - round(n)) > 1e-9 or n < 1:
            raise ValueError(f"duration ({self.duration}) must be a whole number of chunks ({self.chunk})")
        m = self.chunk / self.sample_dt
        if abs(m - round(m)) > 1e-6:
            raise ValueError(f"chunk ({self.chunk}) must be a whole number of sample_dt ({self.sample_dt})")
        if not 0 <= self.t_start < self.duration:
            raise ValueError(f"t_start must be in [0, duration), got {self.t_start}")

    @property
    def n_chunks(self) -> int:
        return int(round(self.duration / self.chunk))

    @property
    def samples_per_chunk(self) -> int:
        return int(round(self.chunk / self.sample_dt))


class WearSums(eqx.Module):
    """Running sums of one realization over the statistics window (all SI).

    time: window length [s]; crossings, pressure_at_crossings: hard counts and sums of the
    sealed pressure [Pa] over crossings, per level; soft_*: the same, soft; reversals,
    soft_reversals: velocity zero crossings; sliding: int |V| dt [m]; ring: int P |V| dt [Pa m];
    pressure: int P dt [Pa s]; hp_pressure, lp_pressure: int P_HP dt, int P_LP dt [Pa s]; energy: int generator power dt [J]; psd: summed periodograms of
    X [m^2 s/rad]; segments: how many; max_abs_x [m]; num_steps; result (SimulationResult code);
    blocked: the blocked periods and their HFO (:class:`wecjax.blocked.BlockedSums`).
    """

    time: jax.Array
    crossings: jax.Array
    pressure_at_crossings: jax.Array
    soft_crossings: jax.Array
    soft_pressure_at_crossings: jax.Array
    reversals: jax.Array
    soft_reversals: jax.Array
    sliding: jax.Array
    ring: jax.Array
    pressure: jax.Array
    hp_pressure: jax.Array
    lp_pressure: jax.Array
    energy: jax.Array
    psd: jax.Array
    segments: jax.Array
    max_abs_x: jax.Array
    num_steps: jax.Array
    result: jax.Array
    blocked: blocked_periods.BlockedSums


def sums_to_arrays(sums: WearSums) -> dict:
    """The sums as a flat {name: numpy array} (``blocked_<field>`` for the blocked periods'), for
    ``numpy.savez``; :func:`sums_from_arrays` inverts it."""
    out = {f.name: np.asarray(getattr(sums, f.name)) for f in dataclasses.fields(WearSums) if f.name != "blocked"}
    out.update({f"blocked_{f.name}": np.asarray(getattr(sums.blocked, f.name)) for f in dataclasses.fields(blocked_periods.BlockedSums)})
    return out


def sums_from_arrays(data) -> WearSums:
    """A :class:`WearSums` from :func:`sums_to_arrays`' form (a dict or an ``np.load`` file);
    KeyError names a missing field."""
    blocked = blocked_periods.BlockedSums(**{f.name: data[f"blocked_{f.name}"] for f in dataclasses.fields(blocked_periods.BlockedSums)})
    return WearSums(**{f.name: data[f.name] for f in dataclasses.fields(WearSums) if f.name != "blocked"}, blocked=blocked)


def _zeros(n_levels, n_freq):
    z = jnp.zeros(())
    return WearSums(
        z,
        jnp.zeros(n_levels),
        jnp.zeros(n_levels),
        jnp.zeros(n_levels),
        jnp.zeros(n_levels),
        z,
        z,
        z,
        z,
        z,
        z,
        z,
        z,
        jnp.zeros(n_freq),
        z,
        z,
        jnp.zeros((), jnp.int32),
        jnp.zeros((), jnp.int32),
        blocked_periods.zeros(n_levels, n_freq),
    )


def _fold_chunk(sums, last_sign, alive, t_a, ts, ys, result, num_steps, params, exc, levels, model, s: StreamSettings):
    """Fold one chunk's samples ``ys`` (SI, at ``ts``) into the running sums of one realization.

    Returns (sums, last velocity sign, whether the realization is still healthy).
    """
    obs = jax.vmap(lambda t, yy: model.observables(t, yy, params, exc))(ts, ys)
    x, v = ys[:, 0], ys[:, 1]
    p = jnp.maximum(obs["P_A"], obs["P_B"])
    # Interval weights: inside the statistics window, and only while the solve is healthy.
    ok = alive & (result == SimulationResult.SUCCESSFUL)
    in_window = (ts[:-1] >= s.t_start) & ok
    dt = s.sample_dt * in_window
    p_mid = 0.5 * (p[:-1] + p[1:])
    speed = 0.5 * (jnp.abs(v[:-1]) + jnp.abs(v[1:]))
    x_safe = jnp.where(jnp.isfinite(x), x, 0.0)
    v_safe = jnp.where(jnp.isfinite(v), v, 0.0)
    count_w, pressure_w = in_window.astype(jnp.float64), jnp.where(in_window, p_mid, 0.0)  # per interval
    at_levels = crossings.level_counts(x_safe, levels)  # one search of the levels for every count
    count, psum = crossings.hard_crossings(x_safe, levels, weights=jnp.stack([count_w, pressure_w]), counts=at_levels)
    if s.soft_width is not None:
        # Both soft sums in one pass over each level's sigmoids (two passes took about a third of
        # a loose fused ensemble's time).
        soft, soft_p = crossings.soft_crossings(x_safe, levels, s.soft_width, weights=jnp.stack([count_w, pressure_w]))
        sv = jax.nn.sigmoid(v_safe / s.soft_velocity_width)
        soft_rev = jnp.sum(jnp.abs(jnp.diff(sv)) * in_window)
    else:
        soft = soft_p = jnp.zeros_like(levels)
        soft_rev = jnp.zeros(())
    v_window = jnp.where(ts >= s.t_start, v_safe, 0.0)  # zeros carry no sign: outside the window nothing counts
    rev, sign = crossings.reversals(v_window[:-1], s.reversal_threshold, last_sign)
    segment_ok = ok & (t_a >= s.t_start)
    psd = spectra.segment_periodogram(x_safe[:-1], s.sample_dt) * segment_ok
    gen = jnp.where(jnp.isfinite(obs["generator_power"]), obs["generator_power"], 0.0)
    new = WearSums(
        time=sums.time + jnp.sum(dt),
        crossings=sums.crossings + count,
        pressure_at_crossings=sums.pressure_at_crossings + psum,
        soft_crossings=sums.soft_crossings + soft,
        soft_pressure_at_crossings=sums.soft_pressure_at_crossings + soft_p,
        reversals=sums.reversals + jnp.where(ok, rev, 0),
        soft_reversals=sums.soft_reversals + soft_rev,
        sliding=sums.sliding + jnp.sum(speed * dt),
        ring=sums.ring + jnp.sum(jnp.where(in_window, p_mid * speed, 0.0) * s.sample_dt),
        pressure=sums.pressure + jnp.sum(jnp.where(in_window, p_mid, 0.0) * s.sample_dt),
        hp_pressure=sums.hp_pressure + jnp.sum(jnp.where(in_window, 0.5 * (obs["P_HP"][:-1] + obs["P_HP"][1:]), 0.0) * s.sample_dt),
        lp_pressure=sums.lp_pressure + jnp.sum(jnp.where(in_window, 0.5 * (obs["P_LP"][:-1] + obs["P_LP"][1:]), 0.0) * s.sample_dt),
        energy=sums.energy + jnp.sum(0.5 * (gen[:-1] + gen[1:]) * dt),
        psd=sums.psd + psd,
        segments=sums.segments + segment_ok,
        max_abs_x=jnp.maximum(sums.max_abs_x, jnp.max(jnp.where(in_window, jnp.abs(x_safe[:-1]), 0.0))),
        num_steps=sums.num_steps + num_steps.astype(jnp.int32),
        result=jnp.where(sums.result == 0, result, sums.result).astype(jnp.int32),
        blocked=blocked_periods.fold_blocked(sums.blocked, x_safe, v_safe, obs, in_window, segment_ok, params, s.sample_dt, levels, at_levels),
    )
    return new, sign, ok


def wear_statistics(
    params: WEC,
    waves: WaveComponents,
    levels,
    *,
    model: AbstractModel = Compressible(),
    settings: StreamSettings = StreamSettings(),
    excitation_dt: float = 0.1,
    solver: diffrax.AbstractSolver | None = None,
) -> WearSums:
    """Integrate one realization over ``settings.duration`` and return its :class:`WearSums`.

    Pure and traceable: ``jax.vmap`` over ``waves`` for an ensemble, ``jax.grad`` through the
    soft sums for gradients. Failed realizations keep ``result`` != 0 (and the sums stop
    growing at the failing chunk); :func:`monte_carlo` leaves them out and says so.

    ``solver`` is a diffrax solver (default Kvaerno3) or a :class:`wecjax.fused.FusedSolver`
    (forward or reverse mode under differentiation, as its ``differentiation`` says; for
    ensembles :func:`ensemble_statistics` batches it, which is where it pays).

    Reverse mode through the diffrax solves replays each chunk's accepted steps
    (:class:`wecjax.ReplayAdjoint`): while the backward pass is in a chunk it holds that chunk's
    record, ``settings.max_steps_per_chunk`` states per realization (10 MB each at the default).
    """
    if isinstance(solver, FusedSolver):
        one = jax.tree_util.tree_map(lambda a: a[None], waves)
        sums = _fused_wear_statistics(params, one, levels, model=model, settings=settings, excitation_dt=excitation_dt, solver=solver)
        return jax.tree_util.tree_map(lambda a: a[0], sums)
    levels = jnp.asarray(levels)
    s = settings
    n = s.samples_per_chunk
    exc_n = int(round(s.chunk / excitation_dt)) + 1
    n_freq = n // 2 + 1
    solver = diffrax.Kvaerno3() if solver is None else solver
    controller = diffrax.PIDController(rtol=s.rtol, atol=s.atol, pcoeff=s.pcoeff, icoeff=s.icoeff)
    adjoint = ReplayAdjoint()
    gain_om, gain = params.body.excitation_omega, params.body.excitation_gain
    local = jnp.arange(n + 1) * s.sample_dt

    def body(carry, k):
        y, sums, last_sign, alive = carry
        t_a = k * s.chunk
        exc = excitation_history(waves, gain_om, gain, None, t0=t_a, dt=excitation_dt, n=exc_n)
        ts = t_a + local
        ys, result, stats = _solve(model, params, exc, y, ts, solver, controller, adjoint, s.max_steps_per_chunk, True)
        new, sign, ok = _fold_chunk(sums, last_sign, alive, t_a, ts, ys, result, stats["num_steps"], params, exc, levels, model, s)
        y_next = jnp.where(ok, ys[-1], y)
        return (y_next, new, sign, ok), None

    init = (model.initial_state(params), _zeros(levels.shape[0], n_freq), jnp.zeros(()), jnp.asarray(True))
    # Rematerialise each chunk in reverse mode: the backward pass then stores one carried
    # state per chunk, not the chunk's whole saved trajectory (memory for 1500 s gradients).
    (_, sums, _, _), _ = jax.lax.scan(jax.checkpoint(body, prevent_cse=False), init, jnp.arange(s.n_chunks))
    return sums


def scaled_structure(model: AbstractModel, params: WEC, scale) -> Structure:
    """``model.jacobian_structure(params)`` on the scaled states u = y / scale, as
    :func:`wecjax.fused.integrate_batch` takes it. Entry (i, j) of d f_u / du is that of
    d f_y / dy times scale_j / scale_i: the low-rank factors a scale as a / scale and b as
    b * scale, so the balance's drops, compliances and flows stay in SI units; the support
    is unchanged (scaling moves no zero)."""
    given = model.jacobian_structure(params)
    low = given.low_rank
    if low is not None:
        given_jacobian, given_switches = low.jacobian, low.switches

        def jacobian(u, a):
            kappa, fa, fb = given_jacobian(u * scale, a)
            return kappa, fa / scale[:, None], fb * scale[:, None]

        switches = None if given_switches is None else (lambda u, a: given_switches(u * scale, a))
        low = LowRank(jacobian, switches, low.balance, low.support)
    block = given.linear_block
    if block is not None:
        block = block._replace(columns=block.columns * scale[jnp.asarray(block.indices)][None, :] / scale[:, None])
    jac = None if given.jacobian is None else (lambda t, u, a: given.jacobian(t, u * scale, a) * scale[None, :] / scale[:, None])
    return Structure(low_rank=low, linear_block=block, jacobian=jac)


def _fused_wear_statistics(
    params: WEC, waves: WaveComponents, levels, *, model: AbstractModel, settings: StreamSettings, excitation_dt: float, solver: FusedSolver
) -> WearSums:
    """:func:`wear_statistics` for a batch of realizations (leading axis of ``waves``) with the
    fused ensemble integrator of :mod:`wecjax.fused`: one loop over batched solves of
    ``solver.batching.chunks_per_solve`` chunks each, whose samples are folded chunk by chunk, lane by
    lane. A lane that fails within a solve keeps the chunks before its failure, as with one solve
    per chunk. With ``solver.batching.max_lanes``, the batch is split into that many lanes or fewer per
    group, as equal as they can be, and the groups run one after another (``lax.map``; the last
    realization repeated to fill the last group, its copies dropped). Each lane's solution does
    not depend on the others, so the grouping changes the results only by rounding.
    Differentiable in the mode of ``solver.differentiation``: in reverse mode the backward pass
    holds the record of one solve per group (each solve is rematerialised when there are
    several), so its memory grows with the number of groups, not with the duration."""
    batch = waves.omega.shape[0]
    groups, size = solver.batching.groups(batch)
    if groups == 1:
        return _fused_group_statistics(params, waves, levels, model=model, settings=settings, excitation_dt=excitation_dt, solver=solver)
    pad = groups * size - batch
    grouped = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]).reshape(groups, size, *a.shape[1:]), waves)
    sums = jax.lax.map(
        lambda w: _fused_group_statistics(params, w, levels, model=model, settings=settings, excitation_dt=excitation_dt, solver=solver), grouped
    )
    return jax.tree_util.tree_map(lambda a: a.reshape(groups * size, *a.shape[2:])[:batch], sums)


def _fused_group_statistics(
    params: WEC, waves: WaveComponents, levels, *, model: AbstractModel, settings: StreamSettings, excitation_dt: float, solver: FusedSolver
) -> WearSums:
    """:func:`_fused_wear_statistics` for one group of lanes, all in one fused batch."""
    levels = jnp.asarray(levels)
    s = settings
    n = s.samples_per_chunk
    per_solve = solver.batching.chunks_per_solve(s.n_chunks, s.chunk)
    exc_n = int(round(per_solve * s.chunk / excitation_dt)) + 1
    n_freq = n // 2 + 1
    batch = waves.omega.shape[0]
    scale = model.state_scale(params)
    gain_om, gain = params.body.excitation_omega, params.body.excitation_gain
    local = jnp.arange(n + 1) * s.sample_dt

    def rhs(t, u, exc):
        return _scaled_rhs(model, t, u, (params, exc), scale)

    def event(u, exc):
        return _cylinder_end_reached(None, u * scale, (params, exc))

    structure = scaled_structure(model, params, scale)

    fold = jax.vmap(
        lambda sums, sign, alive, t_a, ys, result, steps, exc: _fold_chunk(
            sums, sign, alive, t_a, t_a + local, ys, result, steps, params, exc, levels, model, s
        ),
        in_axes=(0, 0, 0, None, 0, 0, 0, 0),
    )

    def body(carry, j):
        # One batched solve over per_solve chunks; the lanes synchronise only at its end.
        u, h, sums, last_sign, alive = carry
        t_a = j * (per_solve * s.chunk)
        exc = jax.vmap(lambda w: excitation_history(w, gain_om, gain, None, t0=t_a, dt=excitation_dt, n=exc_n))(waves)
        sol = fused.integrate_batch(
            rhs,
            exc,
            u,
            t_a,
            s.sample_dt,
            per_solve * n,
            solver,
            rtol=s.rtol,
            atol=s.atol,
            pcoeff=s.pcoeff,
            icoeff=s.icoeff,
            h0=h,
            event=event,
            max_steps=per_solve * s.max_steps_per_chunk,
            structure=structure,
        )
        # A chunk whose samples are all finite was integrated before any failure (samples after
        # a lane stops stay NaN); the first one that is not gets the lane's outcome.
        failure = jnp.where(sol.status == SimulationResult.SUCCESSFUL, SimulationResult.NONFINITE, sol.status).astype(jnp.int32)

        def fold_one(c, i):
            sums, sign, alive = c
            # Scaled back to SI chunk by chunk, where the fold reads them: XLA then fuses the
            # product into the fold, which reads 5 of the 13 states, instead of writing a whole
            # copy of the solve's samples (2.7 % of a fused ensemble's time, 8 lanes x 300 s).
            part = jax.lax.dynamic_slice_in_dim(sol.ys, i * n, n + 1, axis=1) * scale
            finite = jnp.all(jnp.isfinite(part), axis=(1, 2))
            result = jnp.where(finite, SimulationResult.SUCCESSFUL, failure).astype(jnp.int32)
            steps = jnp.where(i == 0, sol.num_steps, 0)  # the solve's steps, counted once
            return fold(sums, sign, alive, t_a + i * s.chunk, part, result, steps, exc), None

        (new, sign, ok), _ = jax.lax.scan(fold_one, (sums, last_sign, alive), jnp.arange(per_solve))
        u_next = jnp.where(ok[:, None], sol.ys[:, -1], u)
        return (u_next, sol.h, new, sign, ok), None

    u0 = jnp.broadcast_to(model.initial_state(params) / scale, (batch, scale.shape[0]))
    zeros = jax.vmap(lambda _: _zeros(levels.shape[0], n_freq))(jnp.arange(batch))
    init = (u0, jnp.full((batch,), solver.controller.first_step), zeros, jnp.zeros((batch,)), jnp.ones((batch,), bool))
    n_solves = s.n_chunks // per_solve
    if solver.reverse and n_solves > 1:
        # Reverse mode: rematerialise each solve, so the backward pass holds one solve's record of
        # accepted steps at a time (memory independent of the duration) for one more forward solve.
        body = jax.checkpoint(body, prevent_cse=False)
    (_, _, sums, _, _), _ = jax.lax.scan(body, init, jnp.arange(n_solves))
    return sums


def ensemble_statistics(
    params: WEC,
    sea,
    keys,
    levels,
    *,
    model: AbstractModel = Compressible(),
    settings: StreamSettings = StreamSettings(),
    scheme: str = "paper",
    solver: diffrax.AbstractSolver | FusedSolver | None = None,
) -> WearSums:
    """:func:`wear_statistics` for every key, jitted with the parameters and the sea state as
    traced arguments (their float values too), so a sweep over parameter values or sea states
    compiles once per shape.

    ``solver``: a diffrax solver (default ``diffrax.Kvaerno3()``; the ensemble is a ``vmap``
    of per-realization solves, and reverse-mode gradients work), or a
    :class:`wecjax.fused.FusedSolver` (fused solves of the whole ensemble, each over
    ``batching.solve_length`` seconds of chunks, several times faster (the performance page);
    forward-mode derivatives (``jax.jacfwd``), or reverse mode with
    ``FusedSolver(differentiation=Reverse())``).
    """
    return _ensemble_statistics(traced_floats(params), traced_floats(sea), keys, levels, model=model, settings=settings, scheme=scheme, solver=solver)


@eqx.filter_jit
def _ensemble_statistics(params, sea, keys, levels, *, model, settings, scheme, solver):
    from .waves import realize

    waves = jax.vmap(lambda k: realize(k, sea, scheme=scheme))(keys)
    if isinstance(solver, FusedSolver):
        return _fused_wear_statistics(params, waves, levels, model=model, settings=settings, excitation_dt=0.1, solver=solver)
    return jax.vmap(lambda w: wear_statistics(params, w, levels, model=model, settings=settings, solver=solver))(waves)


@eqx.filter_jit
def _sharded_statistics(params, keys, levels, sea, mesh, model, settings, scheme, solver):
    from jax.sharding import PartitionSpec

    axis = mesh.axis_names[0]

    def local(k, params, sea, levels):  # one device's share, as ensemble_statistics of that share alone
        return ensemble_statistics(params, sea, k, levels, model=model, settings=settings, scheme=scheme, solver=solver)

    # check_vma=False: the solver's loop carries start replicated (constants) and become per-device.
    # The parameters go in as replicated inputs, not closed over: arrays that come out of a sharded
    # computation (an optimiser's step on a gradient from here) carry the mesh in their types, and
    # reverse mode's zeros for them inside the shard_map would then name the wrong mesh.
    return jax.shard_map(
        local, mesh=mesh, in_specs=(PartitionSpec(axis), PartitionSpec(), PartitionSpec(), PartitionSpec()), out_specs=PartitionSpec(axis), check_vma=False
    )(keys, params, sea, jnp.asarray(levels))


def sharded_ensemble_statistics(
    params: WEC,
    sea,
    keys,
    levels,
    *,
    devices=None,
    model: AbstractModel = Compressible(),
    settings: StreamSettings = StreamSettings(),
    scheme: str = "paper",
    solver: FusedSolver = FusedSolver(),
) -> WearSums:
    """:func:`ensemble_statistics` with the realizations split evenly over ``devices`` (default:
    every local device), each device running its share independently (``jax.shard_map``; no
    communication inside the solve, so no device waits for another's steps).

    On a CPU, ``jax.config.update("jax_num_cpu_devices", N)`` right after importing jax gives
    N host devices, and this then uses N cores from one process (``wecjax run`` does this with
    ``--devices``). ``len(keys)`` must be a multiple of the number of devices; ``solver`` must
    be a :class:`wecjax.fused.FusedSolver`.

    On one device this is bit for bit :func:`ensemble_statistics`. On several, XLA compiles the
    per-device program differently (threading), and the adaptive steps carry the last-digit
    differences on: measured 6e-7 relative in ring wear (8 x 100 s at 1e-6 on 2 devices against
    two 4-realization calls on one). Dask workers (:mod:`wecjax.study`) are the route that is
    bit-identical whatever the worker count.
    """
    from jax.sharding import Mesh

    if not isinstance(solver, FusedSolver):
        # diffrax's root finder checks pytree structures that shard_map's per-device types change.
        raise ValueError("sharded_ensemble_statistics needs solver=FusedSolver(); for diffrax solvers use ensemble_statistics")
    devices = jax.local_devices() if devices is None else list(devices)
    n = len(devices)
    if n < 1 or keys.shape[0] % n:
        raise ValueError(f"{keys.shape[0]} realizations do not split evenly over {n} devices")
    mesh = Mesh(np.array(devices), ("realization",))
    return _sharded_statistics(traced_floats(params), keys, jnp.asarray(levels), traced_floats(sea), mesh, model, settings, scheme, solver)


def confidence_interval(samples, axis=0, level=0.95):
    """Mean, standard deviation and the half-width of the Student-t confidence interval."""
    from scipy import stats

    samples = np.asarray(samples, dtype=float)
    n = samples.shape[axis]
    mean = samples.mean(axis=axis)
    std = samples.std(axis=axis, ddof=1) if n > 1 else np.zeros_like(mean)
    half = stats.t.ppf(0.5 + level / 2, n - 1) * std / np.sqrt(n) if n > 1 else np.full_like(mean, np.inf)
    return mean, std, half


def paired_ratio(a, b, level: float = 0.95):
    """The ratio mean(a) / mean(b) of paired samples (a_i, b_i from the same realization, e.g.
    the same wave key under two models) and the half-width of its ``level`` confidence interval,
    by the delta method: var(R) ~ (s_a^2 - 2 R s_ab + R^2 s_b^2) / (n mean(b)^2), Student-t. Pairing
    removes the sea's variability that both share (the interval is much narrower than that of
    two independent means)."""
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired_ratio needs two 1-d samples of one length, got shapes {a.shape} and {b.shape}")
    n = a.shape[0]
    ratio = a.mean() / b.mean()
    if n < 2:
        return float(ratio), float("inf")
    cov = np.cov(a, b, ddof=1)
    var = (cov[0, 0] - 2 * ratio * cov[0, 1] + ratio**2 * cov[1, 1]) / (n * b.mean() ** 2)
    return float(ratio), float(stats.t.ppf(0.5 + level / 2, n - 1) * np.sqrt(max(var, 0.0)))


def band_ratio(compressible: dict, incompressible: dict, *, lo: float, hi: float, key: str = "bore_wear_rate", level: float = 0.95):
    """The paired ratio (:func:`paired_ratio`) of ``key`` averaged over the bore levels in
    [lo, hi] [m], between two :func:`monte_carlo` results of the same keys (e.g. the compressible
    and the incompressible model): per realization, the level mean of each, over the
    realizations that both solved. Returns (ratio, half-width)."""
    levels = np.asarray(compressible["levels"])
    band = (levels >= lo - 1e-12) & (levels <= hi + 1e-12)
    if not band.any():
        raise ValueError(f"no bore level in [{lo}, {hi}] m")
    both = compressible["good"] & incompressible["good"]

    def per(result):  # the good realizations' rows, for those good in both
        rows = np.flatnonzero(result["good"])
        keep = both[rows]
        return np.asarray(result["per_realization"][key])[keep][:, band].mean(axis=1)

    return paired_ratio(per(compressible), per(incompressible), level)


def monte_carlo(sums: WearSums, levels, *, wear_params: wear.WearParameters = wear.WearParameters(), level: float = 0.95) -> dict:
    """Ensemble statistics from stacked per-realization sums (leading axis = realization).

    Returns numpy arrays: for each quantity q, ``q`` (mean), ``q_std``, ``q_ci`` (half-width of
    the ``level`` confidence interval of the mean); ``n_realizations`` used, ``n_failed`` left
    out. Rates are per realization, then averaged (each realization has the same window).
    """
    levels = np.asarray(levels)
    result = np.asarray(sums.result)
    good = result == 0
    get = lambda a: np.asarray(a)[good]  # noqa: E731
    time = get(sums.time)
    if good.sum() == 0:
        raise ValueError("every realization failed; nothing to average")
    per = {
        "crossing_rate": get(sums.crossings) / time[:, None],
        "soft_crossing_rate": get(sums.soft_crossings) / time[:, None],
        "bore_wear_rate": np.asarray(wear.bore_wear_rate(get(sums.pressure_at_crossings), time[:, None], wear_params)),
        "soft_bore_wear_rate": np.asarray(wear.bore_wear_rate(get(sums.soft_pressure_at_crossings), time[:, None], wear_params)),
        "ring_wear_rate": np.asarray(wear.ring_wear_rate(get(sums.ring), time, wear_params)),
        "velocity_zero_crossing_rate": get(sums.reversals) / time,
        "soft_velocity_zero_crossing_rate": get(sums.soft_reversals) / time,
        "sliding_speed": get(sums.sliding) / time,
        "mean_cylinder_pressure": get(sums.pressure) / time,
        "mean_hp_pressure": get(sums.hp_pressure) / time,
        "mean_lp_pressure": get(sums.lp_pressure) / time,
        "mean_power": get(sums.energy) / time,
        "max_abs_x": get(sums.max_abs_x),
        **_blocked_rates(jax.tree_util.tree_map(get, sums.blocked), time, wear_params),
    }
    out = {"levels": levels, "n_realizations": int(good.sum()), "n_failed": int((~good).sum()), "confidence_level": level, "good": good}
    for name, values in per.items():
        m, sd, half = confidence_interval(values, level=level)
        out[name], out[name + "_std"], out[name + "_ci"] = m, sd, half
    # Mean sealed pressure at the crossings of each level, pooled over realizations.
    counts = get(sums.crossings).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["mean_pressure"] = np.where(counts > 0, get(sums.pressure_at_crossings).sum(axis=0) / counts, np.nan)
    seg = get(sums.segments)
    out["psd"] = get(sums.psd).sum(axis=0) / max(seg.sum(), 1)
    out.update(_blocked_pooled(jax.tree_util.tree_map(get, sums.blocked)))
    out["psd_blocked"] = get(sums.blocked.psd).sum(axis=0) / max(seg.sum(), 1)
    out["per_realization"] = per
    return out


def _blocked_rates(b, time, wear_params) -> dict:
    """The blocked periods' per-realization rates (:mod:`wecjax.blocked`), from the good
    realizations' sums; a realization without a completed period has 0 cycles per period."""
    with np.errstate(invalid="ignore", divide="ignore"):
        cycles = np.nan_to_num(np.asarray(b.cycles) / np.asarray(b.periods))
    return {
        "blocked_fraction": np.asarray(b.time) / time,
        "blocked_period_rate": np.asarray(b.periods) / time,
        "hfo_cycles_per_blocked_period": cycles,
        "blocked_crossing_rate": np.asarray(b.crossings) / time[:, None],
        "blocked_entry_rate": np.asarray(b.entry_positions) / time[:, None],
        "blocked_bore_wear_rate": np.asarray(wear.bore_wear_rate(np.asarray(b.pressure_at_crossings), time[:, None], wear_params)),
    }


def _blocked_pooled(b) -> dict:
    """The blocked periods' figures pooled over the good realizations: the amplitude histogram and
    its median, mean amplitudes, deceleration and dead band, and the valves that ended them."""
    periods, entries = np.sum(b.periods), np.sum(b.entries)
    hist = np.asarray(b.amplitude_hist).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):  # NaN where no period was seen
        return {
            "blocked_periods": float(periods),
            "hfo_amplitude_histogram": hist,
            "hfo_amplitude_median": blocked_periods.histogram_median(hist),
            "hfo_amplitude_mean": float(np.sum(b.amplitude_sum) / periods),
            "entry_amplitude_mean": float(np.sum(b.entry_amplitude) / entries),
            "entry_deceleration_mean": float(np.sum(b.entry_deceleration) / entries),
            "dead_band_mean": float(np.sum(b.dead_band) / entries),
            "blocked_exits": {v: float(c) for v, c in zip(blocked_periods.VALVES, np.asarray(b.exits).sum(axis=0))},
        }
