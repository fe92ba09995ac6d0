"""Shared pieces of the benchmark scripts: solver runners, the wear-profile errors, records.

A script run as ``python benchmarks/x.py`` has this folder first on ``sys.path``, so it imports
``_harness`` (and ``_numpy_model``, ``_casadi_model``) as it is; :func:`run_child` puts the
folder on a child's ``PYTHONPATH`` for the same reason.

Every solver integrates the compressible model on scaled states from wecjax's initial state
under the same excitation table (the realization's force and rate every 0.1 s, the table
wecjax's streaming statistics build chunk by chunk). Its solution is sampled every 0.01 s
and reduced to the bore wear-rate profile and the ring wear rate with the formulas of
``wecjax.montecarlo.wear_statistics`` (:func:`wear_from_samples`, a numpy transcription: the
sealed pressure max(P_A, P_B) at interval midpoints, hard level crossings, the trapezoidal
int P |V| dt, statistics from ``t_start``).

Two errors of a run against a reference on the same realizations (same keys):

* **statistical** (:func:`ensemble_error`, ``throughput.py``'s default criterion): the error of
  the ensemble-mean bore wear-rate profile, max over levels of |mean h_b(X) - mean h_b,ref(X)|
  relative to max mean h_b,ref, and of the ensemble-mean ring wear rate, relative; the larger of
  the two. This is what a Monte Carlo wear estimate uses.
* **pathwise** (:func:`errors`): the same two parts realization by realization, the larger,
  maximised over the realizations. Near 1 % it is set by single level crossings that flip.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

import _numpy_model as npm  # benchmarks/ is sys.path[0] of a script run as `python benchmarks/x.py`

HERE = Path(__file__).resolve().parent
RECORDS = HERE / "records"


# --- the fused solver as the commands use it -----------------------------------------------------


def request_loop_kernels() -> bool:
    """Ask for XLA's whole-loop kernels as ``wecjax run`` does (before JAX starts)."""
    from wecjax.fused import request_loop_kernels as request

    return request()


def loop_kernels_active() -> bool:
    from wecjax.fused import loop_kernels_active as active

    return active()


def run_solver(rtol: float, side: str | None = None):
    """The fused solver ``wecjax run`` integrates the compressible model with at ``rtol``; with
    ``side`` "loose" or "tight", that side of its switch at any tolerance."""
    from wecjax.fused import presets

    return {None: presets.for_model("compressible", rtol), "loose": presets.RUN_LOOSE, "tight": presets.RUN}[side]


def optimise_solver(mode: str):
    """The fused solver ``wecjax optimise --gradient mode`` ("forward" or "reverse") differentiates."""
    from wecjax.fused import presets

    return presets.OPTIMISE if mode == "forward" else presets.OPTIMISE_REVERSE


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
    """The design objective of ``gradient.py``: wecjax.design.WearObjective at Hs = 4.25 m, Tp = 9.5 s, soft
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
        penalty=dz.Penalty(power_target=1.4e5, power_scale=3e3, bore_ref=1.2e-14, ring_ref=9e-12),
    )


GRADIENT_SOLVERS = ("forward", "reverse", "diffrax")


def gradient_solver(name: str):
    """The solvers of ``gradient.py --solvers`` by name: "forward" and "reverse" are the fused
    solver as ``wecjax optimise --gradient forward|reverse`` builds it (Kvaerno3 without the
    valve-aware Newton iteration, the loop-kernel groups; forward-mode tangents or the discrete
    adjoint); "diffrax" is None, ``wecjax.design``'s vmapped diffrax solves in reverse mode.
    The names of older records, "fused-plain-kernel" and "fused-plain-reverse", are the first two."""
    name = {"fused-plain-kernel": "forward", "fused-plain-reverse": "reverse"}.get(name, name)
    if name not in GRADIENT_SOLVERS:
        raise ValueError(f"unknown gradient solver {name!r}; known: {', '.join(GRADIENT_SOLVERS)}")
    return None if name == "diffrax" else optimise_solver(name)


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
    """A wecjax solver by name:

    * "fused": the fused ensemble solver as ``wecjax run`` builds it for the compressible model
      at ``rtol`` (:func:`run_solver`: looser than 2e-5 Kvaerno3 with the loose-tolerance
      settings, otherwise Kvaerno4 with the tight ones);
    * "fused-loose", "fused-tight": one side of that switch at any tolerance;
    * "fused-kvaerno3", "fused-kvaerno4", "fused-rodas3", ...: ``FusedSolver(method=...)`` with
      its defaults;
    * a diffrax solver ("Kvaerno3", ...) or one of ``wecjax.solvers`` ("Rodas3", "Ros3p"),
      vmapped over the realizations; "Kvaerno3-GaussJordan": diffrax's Kvaerno3 whose stage
      solves' linear solves are ``wecjax.solvers.GaussJordan`` (the fused solver's inverse)
      instead of lineax's LU.

    Any fused name followed by ":path=value,..." has those settings replaced, each named by its
    dotted path in the ``FusedSolver`` tree (values as Python literals), e.g.
    "fused-tight:controller.filter_error=True,newton.iterations=5"."""
    import diffrax

    from wecjax import solvers as rosenbrock
    from wecjax.fused import FusedSolver

    if ":" in solver:  # "name:path=value,...": a fused solver by name with some of its settings replaced
        import ast

        name, _, changes = solver.partition(":")
        made = make_solver(name, rtol)
        if not isinstance(made, FusedSolver):
            raise ValueError(f"setting overrides need a fused solver, not {name!r}")
        items, depth, start = [], 0, 0  # split at the commas outside brackets: a value may be a tuple
        for i, ch in enumerate(changes + ","):
            depth += (ch in "([{") - (ch in ")]}")
            if ch == "," and depth == 0:
                items.append(changes[start:i])
                start = i + 1
        for item in items:
            path, eq, value = item.partition("=")
            if not eq:
                raise ValueError(f"{item!r} in {solver!r}: expected path=value, e.g. newton.iterations=5")
            made = _replace_setting(made, path.strip().split("."), ast.literal_eval(value), solver)
        return made
    if solver == "fused":
        return run_solver(1e-6 if rtol is None else rtol)
    if solver in ("fused-loose", "fused-tight"):
        return run_solver(1e-6, side=solver.split("-")[1])
    if solver.startswith("fused-"):
        return FusedSolver(method=solver.split("-", 1)[1])
    if solver == "Kvaerno3-GaussJordan":
        return rosenbrock.kvaerno3_gauss_jordan()
    return (getattr(diffrax, solver, None) or getattr(rosenbrock, solver))()


def _replace_setting(settings, path: list, value, name: str):
    """``settings`` with the field at the dotted ``path`` replaced (the objects on the way rebuilt,
    so each checks its new values)."""
    import dataclasses

    fields = {f.name for f in dataclasses.fields(settings)}
    if path[0] not in fields:
        raise ValueError(f"{'.'.join(path)!r} in {name!r}: {type(settings).__name__} has no {path[0]!r}; its settings: {sorted(fields)}")
    inner = value if len(path) == 1 else _replace_setting(getattr(settings, path[0]), path[1:], value, name)
    return dataclasses.replace(settings, **{path[0]: inner})


def stream_settings(T, t_start, *, rtol, atol, pcoeff=0.2, icoeff=0.4):
    """The streaming statistics' settings of the throughput case (50 s chunks, hard level
    crossings), for every script that runs its fused ensemble."""
    from wecjax import montecarlo as mc

    return mc.StreamSettings(
        duration=T, t_start=t_start, chunk=50.0, soft_width=None, rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff, max_steps_per_chunk=400_000
    )


COMPARED = ("pressure_at_crossings", "ring", "time", "result", "num_steps")  # the sums every solver's wear is formed from
STATISTICS = ("wear", "all")


def returned_sums(sums, statistics: str) -> dict:
    """What a timed call returns of its ``WearSums``, by name: the :data:`COMPARED` sums
    ("wear"; XLA then drops the folds nothing reads) or every sum ("all")."""
    import dataclasses

    if statistics not in STATISTICS:
        raise ValueError(f"statistics must be one of {STATISTICS}, got {statistics!r}")
    names = COMPARED if statistics == "wear" else [f.name for f in dataclasses.fields(sums)]
    return {name: getattr(sums, name) for name in names}


def wecjax_wear(params, sea, keys, levels, T, t_start, *, rtol, atol, solver="Kvaerno3", pcoeff=0.2, icoeff=0.4, repeats=1, statistics="wear"):
    """wecjax's streaming statistics (jit + vmap over ``keys``): per-realization bore profiles and
    ring wear, the best wall time of ``repeats`` calls after the first (each in ``walls_s``), and
    compile time.

    ``statistics``: "wear", the jitted call returns only the sums the bore and ring wear are
    formed from (:data:`COMPARED`, the outputs every solver here produces), so XLA drops the
    folds nothing reads (the spectra, the blocked periods, the other sums); "all", every sum
    ``wecjax run`` reports."""
    import jax

    from wecjax import montecarlo as mc
    from wecjax.wear import bore_wear_rate, ring_wear_rate

    settings = stream_settings(T, t_start, rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff)
    made = make_solver(solver, rtol) if isinstance(solver, str) else solver

    def fn(p, k):
        return returned_sums(mc.ensemble_statistics(p, sea, k, levels, settings=settings, solver=made), statistics)

    fn = jax.jit(fn)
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
        "ok": bool(np.all(s["result"] == 0)),
        "bore": bore_wear_rate(s["pressure_at_crossings"], s["time"][:, None]),
        "ring": ring_wear_rate(s["ring"], s["time"]),
        "wall_s": wall,
        "walls_s": times,
        "compile_s": max(first - wall, 0.0) if times else None,
        "failed": int(np.sum(s["result"] != 0)),
        "steps": float(np.mean(s["num_steps"])),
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
        repeats=job.get("repeats", 1),
        statistics=job.get("statistics", "wear"),
    )
    return out


def wecjax_pool(keys, levels, T, t_start, *, hs, tp, tol, solver, processes, pin=False, repeats=1, statistics="wear"):
    """The ensemble split over ``processes`` worker processes (one per core), each running its
    share as one jitted ensemble; each compiles, then all start the timed call together (a
    barrier). With ``pin``, worker i is pinned to the i-th CPU of this process's affinity set
    before JAX starts, so XLA runs it on one thread. Returns the merged per-realization results,
    the wall of each of the ``repeats`` timed calls (``walls_s``: the slowest worker's, the calls
    starting together), their median (``wall_s``) and the slowest compile (with ``repeats=0``: no
    timed call, the wall includes the compile). ``statistics`` as in :func:`wecjax_wear`."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    parts = np.array_split(np.asarray(keys), processes)
    b = ctx.Manager().Barrier(processes)
    jobs = [
        dict(keys=k, levels=np.asarray(levels), T=T, t_start=t_start, hs=hs, tp=tp, tol=tol, solver=solver, repeats=repeats, statistics=statistics)
        for k in parts
    ]
    with ctx.Pool(processes, initializer=_wecjax_worker_init, initargs=(b, sorted(os.sched_getaffinity(0)) if pin else None)) as pool:
        res = pool.map(_wecjax_job, jobs, chunksize=1)
    walls = [max(call) for call in zip(*(r["walls_s"] for r in res))] if repeats else [max(r["wall_s"] for r in res)]
    return {
        "ok": all(r["ok"] for r in res),
        "bore": np.concatenate([r["bore"] for r in res]),
        "ring": np.concatenate([r["ring"] for r in res]),
        "wall_s": float(np.median(walls)),
        "walls_s": walls,
        "compile_s": max(r["compile_s"] for r in res) if repeats else None,
        "failed": sum(r["failed"] for r in res),
        "steps": float(np.mean([r["steps"] for r in res])),
    }


def ladder_verdict(rungs, target: float, floor: float | None = None) -> tuple[int | None, bool, bool]:
    """Where a method stands on its tolerance ladder after ``rungs``, its (error, throughput)
    pairs from loose to tight: (the index of its matched rung or None, whether to stop, whether
    it was stopped by ``floor``). The first rung with error at most ``target`` is matched, and
    each next rung replaces it while matched and faster; the ladder stops at the first rung
    after a match that is not, or at an unmatched rung under ``floor`` (realization-s per
    wall-s) before any match."""
    best = None
    for i, (error, throughput) in enumerate(rungs):
        if best is not None:
            if error <= target and throughput > rungs[best][1]:
                best = i
                continue
            return best, True, False
        if error <= target:
            best = i
        elif floor is not None and throughput < floor:
            return None, True, True
    return best, False, False


def realization_errors(bores, rings, ref) -> list:
    """Each realization's wear error against the reference (see the module docstring)."""
    return [wear_error(b, r, rb, rr) for b, r, rb, rr in zip(bores, rings, ref["bore"], ref["ring"])]


def errors(bores, rings, ref) -> float:
    """The pathwise error: the largest wear error over realizations (see the module docstring)."""
    return max(realization_errors(bores, rings, ref))


def ensemble_error(bores, rings, ref) -> float:
    """The statistical error: the wear error of the ensemble means (see the module docstring)."""
    return wear_error(np.mean(np.asarray(bores), axis=0), float(np.mean(rings)), np.mean(np.asarray(ref["bore"]), axis=0), float(np.mean(ref["ring"])))


def first_sea_states(states, n: int | None):
    """The first ``n`` sea states of a ``wecjax.seastates.SeaStates`` (all if ``n`` is None),
    their weights renormalised (``site_study.py``, ``site_gradient.py``)."""
    from wecjax import seastates

    if n is None or n >= len(states.hm0):
        return states
    w = states.weights[:n]
    return seastates.SeaStates(hm0=states.hm0[:n], te=states.te[:n], tp=states.tp[:n], weights=w / w.sum(), source=f"first {n} of {states.source}")


def write_record(benchmark: str, record: dict, name: str | None) -> Path:
    """Write ``record`` as JSON and return its path: ``name`` as given if it has a folder part,
    else ``benchmarks/records/<benchmark>/<name>`` (".json" added if missing; by default the
    current UTC time, e.g. 20270105T1412.json)."""
    import datetime
    import json

    if not name:
        name = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M")
    path = Path(name)
    if path.parent == Path("."):
        path = RECORDS / benchmark / path
    if path.suffix != ".json":
        path = path.with_name(path.name + ".json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1, default=float) + "\n")
    return path


def add_record_option(parser, benchmark: str):
    """``--record [NAME]``: also write the JSON record to ``benchmarks/records/<benchmark>/``
    (see :func:`write_record`)."""
    parser.add_argument(
        "--record",
        nargs="?",
        const="",
        default=None,
        metavar="NAME",
        help=f"also write the JSON record to benchmarks/records/{benchmark}/NAME.json (default NAME: the UTC time), or to NAME if it is a path",
    )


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
    worst = {"numpy": 0.0, "casadi": 0.0 if cas is not None else None}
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


def cached_value(cache, name: str, inputs, compute):
    """(``compute()``, False), or (its value kept beside the ``cache`` file, True) when ``inputs``
    (arrays and strings) are the same as when it was kept; ``cache`` None keeps nothing."""
    import hashlib
    import json

    if cache is None:
        return compute(), False
    digest = hashlib.sha256(b"".join(np.asarray(x).tobytes() if not isinstance(x, str) else x.encode() for x in inputs)).hexdigest()
    path = Path(cache).with_suffix(f".{name}.json")
    if path.exists():
        kept = json.loads(path.read_text())
        if kept.get("inputs") == digest:
            return kept["value"], True
    value = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"inputs": digest, "value": value}))
    return value, False


def reference(params, sea, keys, levels, T, t_start, cache=None, *, solver="Kvaerno3", tol=1e-9, processes=1, pin=False):
    """The tight-tolerance reference on ``keys``: by default diffrax's Kvaerno3 at rtol = atol =
    1e-9 in this process (Kvaerno4/5 exhaust their step budget at 1e-9 here); ``solver="fused"``
    with ``tol=1e-8`` is the fused Kvaerno4 with the tight settings, run on ``processes``
    workers (:func:`wecjax_pool`, the reference machine only), which a 16-realization reference
    needs. ``cache``: an .npz path, reused when it holds the same case (keys, levels, T,
    t_start, machine, sea state, solver and tolerance), so throughput.py and work_precision.py
    can share it."""
    tag = np.concatenate(
        [np.asarray(keys, float).ravel(), np.asarray(levels, float), [T, t_start, float(params.motor.generator_damping), float(sea.hs), float(sea.tp)]]
    )
    if cache is not None and Path(cache).exists():
        with np.load(cache) as data:
            # caches written before the solver and tolerance were kept hold the default reference
            same = (str(data["solver"]) if "solver" in data else "Kvaerno3", float(data["tol"]) if "tol" in data else 1e-9) == (solver, tol)
            if same and data["tag"].shape == tag.shape and np.array_equal(data["tag"], tag):
                return {
                    "bore": data["bore"],
                    "ring": data["ring"],
                    "wall_s": float(data["wall_s"]),
                    "steps": float(data["steps"]),
                    "failed": int(data["failed"]),
                    "solver": solver,
                    "tol": tol,
                    "cached": True,
                }
    if processes > 1:
        ref = wecjax_pool(keys, levels, T, t_start, hs=sea.hs, tp=sea.tp, tol=tol, solver=solver, processes=processes, pin=pin, repeats=0)
    else:
        ref = wecjax_wear(params, sea, keys, levels, T, t_start, rtol=tol, atol=tol, solver=solver, repeats=0)
    if cache is not None:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, tag=tag, bore=ref["bore"], ring=ref["ring"], wall_s=ref["wall_s"], steps=ref["steps"], failed=ref["failed"], solver=solver, tol=tol)
    return {**ref, "solver": solver, "tol": tol, "cached": False}
