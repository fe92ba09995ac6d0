"""Shared pieces of the performance benchmarks: solver runners and the wear-profile error.

Every solver integrates the compressible model on scaled states from wecjax's initial state
under the same excitation table (the realization's force and rate every 0.1 s, the table
wecjax's streaming statistics build chunk by chunk). Its solution is sampled every 0.01 s
and reduced to the bore wear-rate profile and the ring wear rate with the formulas of
``wecjax.montecarlo.wear_statistics`` (:func:`wear_from_samples`, a numpy transcription: the
sealed pressure max(P_A, P_B) at interval midpoints, hard level crossings, the trapezoidal
int P |V| dt, statistics from ``t_start``).

Error of a run: max over levels of |h_b(X) - h_b,ref(X)| relative to max h_b,ref, and the
relative ring-wear error; the larger of the two, maximised over the realizations checked.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _numpy_model as npm  # noqa: E402


def run_child(code: str, args, env=None, what: str = "child") -> dict:
    """Run ``python -c code *args`` in a fresh process (environment ``env``, default this one's,
    with this folder first on its PYTHONPATH, so that the code can import ``_harness``) and return
    the JSON object on its last line of output; exit with its stderr if it fails."""
    import json
    import subprocess

    env = dict(os.environ if env is None else env)
    here = str(Path(__file__).resolve().parent)
    env["PYTHONPATH"] = here + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env)
    if out.returncode:
        sys.exit(f"{what} failed (rc {out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def design_objective(base, duration: float, tol: float = 1e-6):
    """The design objective of the gradient benchmarks (``gradient.py``, ``gradient_accuracy.py``,
    ``gradient_sensitivity.py``): wecjax.design.WearObjective at Hs = 4.25 m, Tp = 9.5 s, soft
    counts, 50 s chunks, statistics from duration / 3, rtol = atol = ``tol``, for ``base``."""
    import wecjax
    from wecjax import design as dz
    from wecjax import montecarlo as mc

    settings = mc.StreamSettings(duration=duration, t_start=duration / 3, chunk=50.0, soft_width=0.02, rtol=tol, atol=tol)
    return dz.WearObjective(
        sea_states=(wecjax.SeaState(4.25, 9.5),),
        weights=(1.0,),
        levels=mc.default_levels(base, 0.05),
        settings=settings,
        power_target=1.4e5,
        power_scale=3e3,
        bore_ref=1.2e-14,
        ring_ref=9e-12,
    )


def gradient_solver(name: str):
    """The solvers of the gradient benchmarks (``gradient.py --solvers``, ``code_ab.py --gradient``)
    by name; None for "diffrax" (``wecjax.design``'s vmapped diffrax solves)."""
    from wecjax.batched import FusedSolver

    kernel = dict(steps_per_write=32, max_lanes=8)  # the loop-kernel settings of wecjax run's study
    solvers = {
        "diffrax": None,
        "fused": FusedSolver(),
        "fused-plain": FusedSolver(low_rank_newton=False),
        "fused-kvaerno4-plain": FusedSolver(method="kvaerno4", low_rank_newton=False),
        "fused-plain-kernel": FusedSolver(low_rank_newton=False, **kernel),
        "fused-kernel": FusedSolver(newton_iterations=5, cut_at_switches=True, **kernel),
        "fused-plain-reverse": FusedSolver(low_rank_newton=False, differentiation="reverse", **kernel),
    }
    if name not in solvers:
        raise ValueError(f"unknown gradient solver {name!r}; known: {', '.join(solvers)}")
    return solvers[name]


def gradient_difference(g: dict, ref: dict) -> float:
    """max_k |g_k - ref_k| / max_k |ref_k| of two gradients keyed by parameter: componentwise
    relative differences would blow up on the components that are nearly zero (d J / d
    area_ratio is 3e-5 of the largest at 1500 s)."""
    return max(abs(g[k] - ref[k]) for k in ref) / max(abs(v) for v in ref.values())


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def wear_from_samples(ts, x, v, p_a, p_b, levels, t_start, k_wear, t_ring):
    """(bore wear rate per level [m/s], ring wear rate [m/s]) from samples at a fixed interval;
    ``k_wear`` [m^2/N] and ``t_ring`` [m] as in ``wecjax.wear.WearParameters`` (passed in, so
    the pool workers need not import JAX)."""
    dt = ts[1] - ts[0]
    w = ts[:-1] >= t_start - 1e-9
    p = np.maximum(p_a, p_b)
    p_mid = 0.5 * (p[:-1] + p[1:])[w]
    speed = 0.5 * (np.abs(v[:-1]) + np.abs(v[1:]))[w]
    lo = np.minimum(x[:-1], x[1:])[w]
    hi = np.maximum(x[:-1], x[1:])[w]
    first = np.searchsorted(levels, lo, side="right")
    stop = np.searchsorted(levels, hi, side="left")
    diff = np.zeros(len(levels) + 1)
    np.add.at(diff, first, p_mid)
    np.add.at(diff, stop, -p_mid)
    psum = np.cumsum(diff)[: len(levels)]
    T = dt * np.count_nonzero(w)
    return k_wear * t_ring * psum / T, k_wear * np.sum(p_mid * speed) * dt / T


def wear_error_parts(bore, ring, ref_bore, ref_ring) -> tuple[float, float]:
    """(bore part, ring part) of the wear error: max over levels of |dh_b| / max h_b,ref, and |dh_ring| / h_ring,ref."""
    return float(np.max(np.abs(bore - ref_bore)) / np.max(ref_bore)), float(abs(ring - ref_ring) / ref_ring)


def wear_error(bore, ring, ref_bore, ref_ring) -> float:
    return max(wear_error_parts(bore, ring, ref_bore, ref_ring))


def _sampled_wear(ts, u, job):
    y = u * job["scale"]
    n_rad = job["B"].shape[0]
    return wear_from_samples(ts, y[:, 0], y[:, 1], y[:, 2 + n_rad], y[:, 3 + n_rad], job["levels"], job["t_start"], job["k_wear"], job["t_ring"])


# --- foreign solvers, one realization per call (process-pool workers) -------------------------


def scipy_job(job):
    """job: dict(method, rtol, atol, d, A, B, C, exc, scale, y0, T, t_start, levels, sample_dt)."""
    from scipy.integrate import solve_ivp

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    d, A, B, C, exc, scale = job["d"], job["A"], job["B"], job["C"], job["exc"], job["scale"]

    def f(t, u):
        return npm.rhs_si(t, u * scale, d, A, B, C, exc) / scale

    ts = np.arange(int(round(job["T"] / job["sample_dt"])) + 1) * job["sample_dt"]
    t0 = time.perf_counter()
    sol = solve_ivp(f, (0.0, job["T"]), job["y0"], method=job["method"], t_eval=ts, rtol=job["rtol"], atol=job["atol"])
    wall = time.perf_counter() - t0
    if not sol.success:
        return {"ok": False, "wall_s": wall, "message": sol.message}
    bore, ring = _sampled_wear(ts, sol.y.T, job)
    return {"ok": True, "wall_s": wall, "bore": bore, "ring": ring, "nfev": int(sol.nfev)}


def casadi_job(job):
    """job: as scipy_job plus force_grid, force (the excitation table) and optionally
    cvodes_options (further CVODES options)."""
    import _casadi_model as cm

    ts = np.arange(int(round(job["T"] / job["sample_dt"])) + 1) * job["sample_dt"]
    t0 = time.perf_counter()
    scale, y0 = job["scale"], job["y0"]
    integ = cm.make_integrator(
        job["d"],
        job["A"],
        job["B"],
        job["C"],
        scale,
        job["force_grid"],
        job["force"],
        ts,
        rtol=job["rtol"],
        atol=job["atol"],
        options=job.get("cvodes_options"),
    )
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        u = cm.solve(integ, y0)
    except RuntimeError as err:
        return {"ok": False, "wall_s": time.perf_counter() - t0, "build_s": build, "message": str(err)[:300]}
    wall = time.perf_counter() - t0
    bore, ring = _sampled_wear(ts, u, job)
    return {"ok": True, "wall_s": wall, "build_s": build, "bore": bore, "ring": ring}


def _pin_worker(cpus):
    """Pin this pool worker (the i-th of its pool) to the i-th of ``cpus``."""
    import multiprocessing as mp

    os.sched_setaffinity(0, {cpus[(mp.current_process()._identity[0] - 1) % len(cpus)]})


def run_pool(fn, jobs, processes, pin=False):
    """Run jobs in a pool of ``processes`` workers (spawned, so no JAX state is forked); return
    (results in order, wall time of the whole batch). With ``pin``, each worker is pinned to
    its own CPU, as ``wecjax_pool(pin=True)`` does."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    with ctx.Pool(processes, initializer=_pin_worker if pin else None, initargs=(sorted(os.sched_getaffinity(0)),) if pin else ()) as pool:
        pool.map(_warm, range(processes))  # start-up (imports) outside the timing
        t0 = time.perf_counter()
        out = pool.map(fn, jobs, chunksize=1)
        wall = time.perf_counter() - t0
    return out, wall


def _warm(_):
    import scipy.integrate  # noqa: F401

    try:
        import casadi  # noqa: F401
    except ImportError:
        pass
    return os.getpid()


def foreign_inputs(params, exc_list, T, t_start, levels, sample_dt=0.01):
    """The numpy pieces the workers need, per realization."""
    from wecjax.wear import WearParameters

    wp = WearParameters()
    p, A, B, C = npm.extract_params(params)
    d = npm._derived(p)
    scale = npm.state_scale(params)
    y0 = npm.initial_state(p, B.shape[0]) / scale
    out = []
    for e in exc_list:
        exc = npm.excitation_arrays(e)
        grid = exc[0] + exc[1] * np.arange(exc[2].shape[-1])
        out.append(
            {
                "d": d,
                "A": A,
                "B": B,
                "C": C,
                "exc": exc,
                "scale": scale,
                "y0": y0,
                "T": T,
                "t_start": t_start,
                "levels": np.asarray(levels, float),
                "sample_dt": sample_dt,
                "force_grid": grid,
                "force": exc[2],
                "k_wear": wp.wear_coefficient,
                "t_ring": wp.ring_thickness,
            }
        )
    return out


# --- wecjax -----------------------------------------------------------------------------------


def make_solver(solver: str, rtol: float | None = None):
    """A wecjax solver by name: a diffrax solver ("Kvaerno3", ...), one of ``wecjax.solvers``
    ("Rodas3", "Ros3p"), or the fused ensemble integrator: "fused" (Kvaerno4, as ``wecjax run`` uses it for the
    compressible model; with loop kernels and a tolerance looser than 2e-5 (1e-5 until 2026-12-22), Kvaerno3 with its loose-tolerance settings), "fused-plain" (Kvaerno3 without the valve-aware Newton iteration, as ``wecjax optimise``
    uses it), "fused-newton3" ("fused" at a loose tolerance, with at most 3 Newton iterations instead of 5; with the cuts at the valves' kinks before 2026-12-23, evening, with their balance since), "fused-kvaerno4-loose" ("fused" at a loose tolerance, cuts, filter and up to 5 iterations, with Kvaerno4, as before 2026-12-21, instead of Kvaerno3), "fused-loose" and "fused-tight" ("fused" with the settings it has above and at or below its switch, 2e-5, at any tolerance), "fused-kvaerno3" (the default ``FusedSolver()``), "fused-full-jacobian" ("fused" without the linear block of
    the radiation states: every state's Jacobian tangent and one 13 x 13 inverse), "fused-rodas3", "fused-kvaerno4-newton2" (Kvaerno4
    with 2 Newton iterations per stage instead of 3). Any fused name followed by
    ":field=value,..." has those ``FusedSolver`` fields replaced (values as Python literals), e.g.
    "fused-tight:filter_error=True,newton_iterations=5". The loose-tolerance settings check the
    samples of steps across a valve switch and hold X and V to a tenth of the tolerance since
    2026-12-22 (late night); as they were before, with every name derived from them:
    "fused-loose:check_samples_at_switches=False,state_tolerance_factors=()"."""
    import diffrax

    from wecjax import batched
    from wecjax import solvers as rosenbrock

    if ":" in solver:  # "name:field=value,...": a fused solver by name with some of its fields replaced
        import ast
        import dataclasses

        name, _, changes = solver.partition(":")
        made = make_solver(name, rtol)
        if not isinstance(made, batched.FusedSolver):
            raise ValueError(f"field overrides need a fused solver, not {name!r}")
        fields = {f.name for f in dataclasses.fields(made)}
        change = {}
        items, depth, start = [], 0, 0  # split at the commas outside brackets: a value may be a tuple
        for i, ch in enumerate(changes + ","):
            depth += (ch in "([{") - (ch in ")]}")
            if ch == "," and depth == 0:
                items.append(changes[start:i])
                start = i + 1
        for item in items:
            key, eq, value = item.partition("=")
            if not eq or key not in fields:
                raise ValueError(f"{item!r} in {solver!r}: expected field=value with a FusedSolver field")
            change[key] = ast.literal_eval(value)
        return dataclasses.replace(made, **change)
    if solver == "fused":  # as wecjax run's study builds it for the compressible model at this tolerance
        from wecjax.study import fused_solver

        return fused_solver("compressible", 1e-6 if rtol is None else rtol)
    if solver in ("fused-loose", "fused-tight"):  # one side of fused_solver's switch (2e-5 since 2026-12-22; 1e-5 before), whatever the tolerance
        from wecjax.study import fused_solver

        if solver == "fused-loose" and not batched.loop_kernels_active():  # fused_solver has them only with the kernels
            raise ValueError("'fused-loose' needs the loop-kernel request (the scripts' --loop-kernels)")
        return fused_solver("compressible", 1e-4 if solver == "fused-loose" else 1e-6)
    if solver in ("fused-newton3", "fused-kvaerno4-loose"):  # "fused" at a loose tolerance, with one setting changed
        import dataclasses

        from wecjax.study import fused_solver

        change = {
            "fused-newton3": dict(newton_iterations=3),  # at most 3 Newton iterations
            "fused-kvaerno4-loose": dict(method="kvaerno4"),
        }[solver]  # Kvaerno4's tableau (before 2026-12-21)
        return dataclasses.replace(fused_solver("compressible", 1e-4), **change)
    if solver == "fused-plain":  # without the valve-aware Newton iteration
        return batched.FusedSolver(low_rank_newton=False)
    if solver == "fused-full-jacobian":  # "fused" without the radiation states' linear block
        return batched.FusedSolver(method="kvaerno4", linear_block=False)
    if solver == "fused-kvaerno4-newton2":
        return batched.FusedSolver(method="kvaerno4", newton_iterations=2, steps_per_write=32, max_lanes=8 if batched.loop_kernels_active() else None)
    if solver.startswith("fused-"):
        return batched.FusedSolver(method=solver.split("-", 1)[1])
    return (getattr(diffrax, solver, None) or getattr(rosenbrock, solver))()


def stream_settings(T, t_start, *, rtol, atol, pcoeff=0.2, icoeff=0.4):
    """The streaming statistics' settings of the throughput case (50 s chunks, hard level
    crossings), for every script that runs its fused ensemble."""
    from wecjax import montecarlo as mc

    return mc.StreamSettings(
        duration=T, t_start=t_start, chunk=50.0, soft_width=None, rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff, max_steps_per_chunk=400_000
    )


def wecjax_wear(params, sea, keys, levels, T, t_start, *, rtol, atol, solver="Kvaerno3", pcoeff=0.2, icoeff=0.4, repeats=1):
    """wecjax's streaming statistics (jit + vmap over ``keys``): per-realization bore profiles and
    ring wear, the best wall time of ``repeats`` calls after the first, and compile time."""
    import jax

    from wecjax import montecarlo as mc
    from wecjax.wear import bore_wear_rate, ring_wear_rate

    settings = stream_settings(T, t_start, rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff)
    made = make_solver(solver, rtol) if isinstance(solver, str) else solver

    def fn(p, k):
        return mc.ensemble_statistics(p, sea, k, levels, settings=settings, solver=made)

    t0 = time.perf_counter()
    sums = jax.block_until_ready(fn(params, keys))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        if barrier is not None:
            barrier.wait()
        t0 = time.perf_counter()
        sums = jax.block_until_ready(fn(params, keys))
        times.append(time.perf_counter() - t0)
    wall = min(times) if times else first
    s = jax.device_get(sums)
    return {
        "ok": bool(np.all(s.result == 0)),
        "bore": bore_wear_rate(s.pressure_at_crossings, s.time[:, None]),
        "ring": ring_wear_rate(s.ring, s.time),
        "wall_s": wall,
        "compile_s": max(first - wall, 0.0) if times else None,
        "failed": int(np.sum(s.result != 0)),
        "steps": float(np.mean(s.num_steps)),
    }


barrier = None  # set in the pool workers of wecjax_pool, so that their timed calls start together


def _wecjax_worker_init(b, cpus=None):
    global barrier
    barrier = b
    if cpus:
        _pin_worker(cpus)  # before JAX starts: XLA then runs this worker on one thread
    import jax

    jax.config.update("jax_enable_x64", True)


def _wecjax_job(job):
    import wecjax

    params = wecjax.reference_config()
    sea = wecjax.SeaState(job["hs"], job["tp"])
    out = wecjax_wear(
        params,
        sea,
        np.asarray(job["keys"], dtype=np.uint32),
        job["levels"],
        job["T"],
        job["t_start"],
        rtol=job["tol"],
        atol=job["tol"],
        solver=job["solver"],
        repeats=1,
    )
    return out


def wecjax_pool(keys, levels, T, t_start, *, hs, tp, tol, solver, processes, pin=False):
    """The ensemble split over ``processes`` worker processes (one per core), each running its
    share as one jitted ensemble; each compiles, then all start the timed call together (a
    barrier). With ``pin``, worker i is pinned to the i-th CPU of this process's affinity set
    before JAX starts, so XLA runs it on one thread. Returns the merged per-realization results,
    the slowest worker's timed wall and the slowest compile."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    parts = np.array_split(np.asarray(keys), processes)
    b = ctx.Manager().Barrier(processes)
    jobs = [dict(keys=k, levels=np.asarray(levels), T=T, t_start=t_start, hs=hs, tp=tp, tol=tol, solver=solver) for k in parts]
    with ctx.Pool(processes, initializer=_wecjax_worker_init, initargs=(b, sorted(os.sched_getaffinity(0)) if pin else None)) as pool:
        res = pool.map(_wecjax_job, jobs, chunksize=1)
    return {
        "ok": all(r["ok"] for r in res),
        "bore": np.concatenate([r["bore"] for r in res]),
        "ring": np.concatenate([r["ring"] for r in res]),
        "wall_s": max(r["wall_s"] for r in res),
        "compile_s": max(r["compile_s"] for r in res),
        "failed": sum(r["failed"] for r in res),
        "steps": float(np.mean([r["steps"] for r in res])),
    }


def realization_errors(bores, rings, ref) -> list:
    """Each realization's wear error against the reference (see the module docstring)."""
    return [wear_error(b, r, rb, rr) for b, r, rb, rr in zip(bores, rings, ref["bore"], ref["ring"])]


def errors(bores, rings, ref) -> float:
    """The largest wear error over realizations (see the module docstring)."""
    return max(realization_errors(bores, rings, ref))


def check_ports(params, excitation, job, n=50, seed=0):
    """Max relative difference of the numpy and CasADi right-hand sides from wecjax's at ``n``
    random scaled states and times (the ports must be the same function), and of the initial
    states."""
    import jax

    import wecjax

    model = wecjax.Compressible()
    scale = job["scale"]
    jrhs = jax.jit(lambda t, u: model.rhs(t, u * scale, (params, excitation)) / scale)
    try:
        import casadi as ca

        import _casadi_model as cm

        t_sym, u_sym = ca.SX.sym("t"), ca.SX.sym("u", scale.size)
        interp = ca.interpolant("F_exc", "bspline", [[float(v) for v in job["force_grid"]]], [float(v) for v in job["force"]])
        cas = ca.Function("f", [t_sym, u_sym], [cm._rhs(t_sym, u_sym * ca.DM(scale), job["d"], job["A"], job["B"], job["C"], interp(t_sym)) / ca.DM(scale)])
    except ImportError:
        cas = None
    rng = np.random.default_rng(seed)
    worst = {"numpy": 0.0, "casadi": 0.0}
    T = float(job["force_grid"][-1])
    for _ in range(n):
        u = job["y0"] + rng.normal(size=scale.size) * 10.0
        u[0] = rng.uniform(-2.0, 2.0)
        t = rng.uniform(0.0, T)
        ref = np.asarray(jrhs(t, u))
        denom = np.abs(ref) + 1e-12 * np.max(np.abs(ref)) + 1e-300
        a = npm.rhs_si(t, u * scale, job["d"], job["A"], job["B"], job["C"], job["exc"]) / scale
        worst["numpy"] = max(worst["numpy"], float(np.max(np.abs(a - ref) / denom)))
        if cas is not None:
            # The B-spline excitation differs from wecjax's Hermite one by ~1e-8 relative.
            b = np.asarray(cas(t, u)).ravel()
            worst["casadi"] = max(worst["casadi"], float(np.max(np.abs(b - ref) / denom)))
    worst["y0"] = float(np.max(np.abs(job["y0"] * scale - np.asarray(model.initial_state(params)))))
    return worst


def reference(params, sea, keys, levels, T, t_start, cache=None):
    """The tight-tolerance reference (Kvaerno3, rtol = atol = 1e-9; Kvaerno4/5 exhaust their step
    budget at this tolerance here). ``cache``: an .npz path; reused when it holds the same case
    (the keys, levels, T and t_start), so throughput.py and work_precision.py can share it."""
    tag = np.concatenate(
        [np.asarray(keys, float).ravel(), np.asarray(levels, float), [T, t_start, float(params.motor.generator_damping), float(sea.hs), float(sea.tp)]]
    )
    if cache is not None and Path(cache).exists():
        with np.load(cache) as data:
            if data["tag"].shape == tag.shape and np.array_equal(data["tag"], tag):
                return {
                    "bore": data["bore"],
                    "ring": data["ring"],
                    "wall_s": float(data["wall_s"]),
                    "steps": float(data["steps"]),
                    "failed": int(data["failed"]),
                    "cached": True,
                }
    ref = wecjax_wear(params, sea, keys, levels, T, t_start, rtol=1e-9, atol=1e-9, repeats=0)
    if cache is not None:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, tag=tag, bore=ref["bore"], ring=ref["ring"], wall_s=ref["wall_s"], steps=ref["steps"], failed=ref["failed"])
    return {**ref, "cached": False}


class LoopCase:
    """One group of ``lanes`` lanes of the throughput case (Hs = ``hs``, Tp = ``tp``; scaled states,
    the hooks as ``wecjax.montecarlo`` passes them), for timing the fused loop itself
    (``iteration_cost.py``, ``matrix_reuse.py``): its excitation spans ``t_mid`` plus room for
    ``n2`` steps at the step cap, and :meth:`iterations` runs a solver from the state at ``t_mid``.
    Import it after the loop-kernel request, as JAX is used from here on."""

    def __init__(self, *, lanes: int, seed: int, hs: float, tp: float, t_mid: float, n2: int, tol: float):
        import jax
        import jax.numpy as jnp

        import wecjax
        from wecjax.model import Compressible
        from wecjax.simulate import sea_excitation

        self.params, self.model, self.tol, self.t_mid = wecjax.reference_config(), Compressible(), tol, t_mid
        self.scale = self.model.state_scale(self.params)
        span = t_mid + 2.0 * 0.07 * n2 + 1.0  # room for n2 steps at the step cap after t_mid
        keys = jax.random.split(jax.random.PRNGKey(seed), lanes)
        self.exc = jax.vmap(lambda k: sea_excitation(k, wecjax.SeaState(hs, tp), self.params.body, span))(keys)
        self.n_rest = int((span - 1.0 - t_mid) / 0.01)
        self.u0 = jnp.broadcast_to(self.model.initial_state(self.params) / self.scale, (lanes, self.scale.shape[0]))

    def rhs(self, t, u, e):
        return self.model.rhs(t, u * self.scale, (self.params, e)) / self.scale

    def hooks(self, solver) -> dict:
        from wecjax import montecarlo as mc

        return mc._fused_hooks(self.model, self.params, self.scale, solver)

    def solve(self, solver, u, h, t0, n_samples, max_steps, hooks=None, trace_steps=0):
        from wecjax import batched

        return batched.integrate_batch(
            self.rhs,
            self.exc,
            u,
            t0,
            0.01,
            n_samples,
            solver,
            rtol=self.tol,
            atol=self.tol,
            h0=h,
            max_steps=max_steps,
            trace_steps=trace_steps,
            **(self.hooks(solver) if hooks is None else hooks),
        )

    def start(self, solver, hooks=None):
        """The lanes' state and step sizes at ``t_mid``, integrated from rest with ``solver``."""
        import jax

        from wecjax import batched

        warm = jax.jit(lambda u: self.solve(solver, u, None, 0.0, int(round(self.t_mid / 0.01)), 10**7, hooks))(self.u0)
        if not np.all(np.asarray(warm.status) == batched.DONE):
            sys.exit("the run to t-mid did not finish")
        return warm.ys[:, -1], warm.h

    def iterations(self, solver, hooks=None):
        """``fn(u, h, max_steps)``, compiled: ``solver`` from ``t_mid`` for ``max_steps`` loop iterations."""
        import jax

        return jax.jit(lambda u, h, m: self.solve(solver, u, h, self.t_mid, self.n_rest, m, hooks), static_argnums=2)


def loop_progress(sol) -> dict:
    """What a run of loop iterations reached: the simulated seconds and rejected attempts per lane."""
    return {
        "mean_rejected_per_lane": float(np.mean(sol.num_rejected)),
        "simulated_s_per_lane": float(np.mean(np.sum(np.isfinite(np.asarray(sol.ys[:, :, 0])), axis=1)) * 0.01),
    }


def rotating_rounds(fns: dict, u, h, n1: int, n2: int, rounds: int) -> dict:
    """Time per loop iteration [us] of each ``fns[name](u, h, max_steps)``, as the difference of its
    walls at ``n2`` and ``n1`` iterations over ``n2 - n1``, for ``rounds`` rounds in which the
    names alternate, each round starting one name later (the time of a position drifts)."""
    import jax

    names = list(fns)
    times = {name: [] for name in names}
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            walls = []
            for m in (n1, n2):
                t0 = time.perf_counter()
                jax.block_until_ready(fns[name](u, h, m).ys)
                walls.append(time.perf_counter() - t0)
            times[name].append((walls[1] - walls[0]) / (n2 - n1) * 1e6)
    return times
