"""The benchmark scripts: their layout, their pages, and each one run at a tiny size.

Each script runs as a user runs it, ``python benchmarks/<script>.py ... --json``, in a fresh
process (in a temporary folder, so nothing lands in the checkout); the test checks the keys of its
record. The tiny sizes (50 s, one or two realizations) take a second to run and 10-50 s to start
and compile, so those tests are marked slow.
"""

import importlib.machinery
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS = ROOT / "benchmarks"
SCRIPTS = ("throughput", "work_precision", "gradient", "memory", "scaling", "profile_ensemble", "site_study", "site_gradient")
PAGES = (BENCHMARKS / "README.md", ROOT / "docs" / "decisions.md", ROOT / "docs" / "performance.md")


# What a tiny run spends is XLA compiling; at optimisation level 0 and without LLVM's loop
# unrolling it compiles in about 0.6x the time (what the compiled code then computes differs in
# rounding, which these checks do not look at).
FAST_COMPILE = "--xla_backend_optimization_level=0 --xla_backend_extra_options=xla_cpu_disable_loop_unrolling"


def run(script, *args, cwd, timeout=600):
    """``python benchmarks/<script>.py *args`` in ``cwd``, compiling fast; its JSON record (the
    last object on stdout)."""
    env = dict(os.environ)
    if "--xla_backend" not in env.get("XLA_FLAGS", ""):
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {FAST_COMPILE}".strip()
    cmd = [sys.executable, str(BENCHMARKS / f"{script}.py"), *map(str, args)]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)
    assert out.returncode == 0, f"{script} failed:\n{out.stderr[-3000:]}"
    text = out.stdout
    return json.loads(text[text.index("{") : text.rindex("}") + 1])


def test_no_benchmark_script_shadows_a_module():
    # The benchmarks run their children with the benchmarks folder first on PYTHONPATH
    # (_harness.run_child), and a script run as `python benchmarks/x.py` has it first on
    # sys.path: a script named like a module would be imported in its place. A script once named
    # distributed.py did that to Dask's `distributed`, and every Dask run of it failed for days.
    path = [p for p in sys.path if Path(p or ".").resolve() != BENCHMARKS]
    scripts = sorted(p.stem for p in BENCHMARKS.glob("*.py"))
    assert "throughput" in scripts and "scaling" in scripts  # the folder was found
    shadowing = [s for s in scripts if s in sys.stdlib_module_names or importlib.machinery.PathFinder.find_spec(s, path)]
    assert not shadowing, f"benchmarks/ scripts named like importable modules: {shadowing}"


def test_eight_scripts_their_helpers_and_no_path_edits():
    files = sorted(p.stem for p in BENCHMARKS.glob("*.py"))
    assert sorted(f for f in files if not f.startswith("_")) == sorted(SCRIPTS)
    assert len(SCRIPTS) <= 8
    for p in BENCHMARKS.glob("*.py"):
        assert not re.search(r"sys\.path\.(insert|append)|sys\.path\s*=", p.read_text()), f"{p.name} edits sys.path"


def test_the_pages_are_short_and_cite_only_records_that_exist_and_every_record_is_cited():
    assert len((BENCHMARKS / "README.md").read_bytes()) <= 8 * 1024
    assert len((ROOT / "docs" / "decisions.md").read_bytes()) <= 45 * 1024
    texts = {p: p.read_text() for p in PAGES}
    records = BENCHMARKS / "records"
    cited = set()
    for text in texts.values():
        for folder, name in re.findall(r"records/([a-z_]+)/([A-Za-z0-9_.{},-]+\.(?:json|png))", text):
            m = re.fullmatch(r"(.*)\{(.*)\}(.*)", name)  # site_n{4,8,16}.json
            for n in [m[1] + v + m[3] for v in m[2].split(",")] if m else [name]:
                assert (records / folder / n).is_file(), f"a page cites records/{folder}/{n}, which does not exist"
                cited.add(f"{folder}/{n}")
    for f in records.rglob("*"):
        if f.is_file():
            folder = f.parent.relative_to(records).as_posix()
            # cited in full, or by its name on a page that cites its folder
            assert f"{folder}/{f.name}" in cited or any(f"records/{folder}/" in t and f.name in t for t in texts.values()), f"no page cites {f}"
    assert not [f for f in records.iterdir() if f.is_file()], "records belong in records/<benchmark>/"


def test_every_script_answers_help(tmp_path):
    pipe = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    procs = {s: subprocess.Popen([sys.executable, str(BENCHMARKS / f"{s}.py"), "--help"], cwd=tmp_path, **pipe) for s in SCRIPTS}
    for s, p in procs.items():
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, f"{s} --help:\n{err.decode()[-2000:]}"
        assert b"usage:" in out


def with_harness(code: str, cwd) -> str:
    """The stdout of ``python -c code`` with the benchmarks folder first on ``PYTHONPATH``, as the
    scripts have it (so ``import _harness`` works)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(BENCHMARKS), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_the_statistical_error_reads_the_ensemble_means_and_the_pathwise_the_worst_realization(tmp_path):
    # 16 realizations agree with the reference but for one level of one (a flipped crossing, 10 %
    # of the profile's peak): pathwise 10 %, statistical a sixteenth of it.
    code = (
        "import numpy as np, _harness as hz\n"
        "ref = {'bore': np.ones((16, 5)), 'ring': np.ones(16)}\n"
        "bore = ref['bore'].copy(); bore[3, 2] += 0.1\n"
        "print(hz.errors(bore, ref['ring'], ref), hz.ensemble_error(bore, ref['ring'], ref))\n"
    )
    pathwise, statistical = map(float, with_harness(code, tmp_path).split())
    assert pathwise == pytest.approx(0.1) and statistical == pytest.approx(0.1 / 16)


def test_a_ladder_takes_its_fastest_matched_rung_and_stops_at_the_first_that_is_not(tmp_path):
    # (error, throughput) rungs, loose to tight, target 1 %: matched from the second, faster at the
    # third, slower at the fourth, where it stops. An unmatched rung under
    # the floor stops a ladder before any match; a ladder that runs out keeps its last match.
    code = (
        "import _harness as hz\n"
        "print(hz.ladder_verdict([(0.05, 100), (0.008, 150), (0.005, 180), (0.004, 170)], 0.01))\n"
        "print(hz.ladder_verdict([(0.05, 100), (0.008, 150), (0.005, 180)], 0.01))\n"
        "print(hz.ladder_verdict([(0.05, 100), (0.008, 150), (0.02, 180)], 0.01))\n"
        "print(hz.ladder_verdict([(0.05, 100), (0.03, 40)], 0.01, floor=50))\n"
    )
    assert with_harness(code, tmp_path).split("\n")[:4] == ["(2, True, False)", "(2, False, False)", "(1, True, False)", "(None, True, True)"]


TINY = ("--duration", 50, "--t-start", 10)


@pytest.mark.slow
def test_throughput_at_a_tiny_size(tmp_path):
    # The reference at the ladder's one rung, so one program compiles; a target of 100 % so that
    # the ensemble is timed and the ratios exist. CVODES only where CasADi is installed.
    rec = run(
        "throughput", "--json", *TINY, "--realizations", 2, "--check-realizations", 2, "--tolerances", 1e-3, "--target", 1.0, "--methods", "LSODA",
        "--processes", 1, "--reference-solver", "fused", "--reference-tol", 1e-3, "--reference-cache", tmp_path / "ref.npz", "--record", tmp_path / "t.json",
        cwd=tmp_path,
    )  # fmt: skip
    for key in ("speedup_vs_best_scipy", "best_scipy_method", "speedup_vs_compiled", "wear_profile_error", "n_realizations"):
        assert key in rec
    assert rec["criterion"] == "statistical" and rec["best_scipy_method"] == "LSODA" and rec["n_realizations"] == 2
    assert rec["speedup_vs_best_scipy"] > 0 and rec["wear_profile_error"] == 0.0  # the reference is the rung itself
    assert {"error_statistical", "error_pathwise", "errors_per_realization"} <= set(rec["ladder"][0])
    assert json.loads((tmp_path / "t.json").read_text())["wecjax_throughput"] == rec["wecjax_throughput"]
    assert rec["wecjax_throughput_all_statistics"] > 0 and rec["speedup_vs_best_scipy_all_statistics"] > 0
    walls = rec["wecjax_walls_s"]  # the figure is the median of --repeats (3) timed calls
    assert len(walls) == 3 and rec["wecjax_throughput"] == pytest.approx(2 * rec["duration_s"] / sorted(walls)[1], rel=1e-12)


@pytest.mark.slow
def test_work_precision_at_a_tiny_size(tmp_path):
    rec = run(
        "work_precision", "--json", *TINY, "--realizations", 2, "--solvers", "fused", "--tolerances", 1e-3,
        "--reference-solver", "fused", "--reference-tol", 1e-3, "--reference-cache", tmp_path / "ref.npz", "--record", tmp_path / "wp.json",
        cwd=tmp_path,
    )  # fmt: skip
    point = rec["points"][0]
    assert point["method"] == "wecjax fused" and point["error"] == 0.0 and point["error_statistical"] == 0.0 and point["throughput"] > 0
    assert (tmp_path / "wp.json").is_file() and (tmp_path / "wp.png").is_file()  # the plot beside the record


@pytest.mark.slow
def test_gradient_at_a_tiny_size(tmp_path):
    rec = run("gradient", "--json", "--realizations", 1, "--durations", 50, "--solvers", "forward", "--repeats", 1, cwd=tmp_path)
    row = rec["runs"][0]
    assert row["solver"] == "forward" and row["gradient_over_forward"] > 0 and row["central_fd_8_over_gradient"] > 0
    assert len(row["gradient"]["gradient"]) == 7 and row["gradient"]["peak_rss_mb"] > 0


@pytest.mark.slow
def test_memory_at_a_tiny_size(tmp_path):
    rec = run("memory", "--json", "--configs", "2x50", cwd=tmp_path)
    assert rec["runs"][0]["peak_rss_mb"] > 0 and rec["runs"][0]["failed"] == 0 and rec["relative_to_first"] == {"2x50": 1.0}


@pytest.mark.slow
def test_scaling_at_a_tiny_size(tmp_path):
    rec = run("scaling", "--json", "--realizations", 2, "--batch", 1, "--duration", 50, "--workers", 1, "--devices", 1, cwd=tmp_path)
    assert set(rec["runs"]) == {"in-process", "dask-1"}
    assert rec["runs"]["dask-1"]["speedup_vs_one_worker"] == 1.0
    assert rec["runs"]["dask-1"]["bore_peak"] == pytest.approx(rec["runs"]["in-process"]["bore_peak"], rel=1e-6)


@pytest.mark.slow
def test_profile_ensemble_at_a_tiny_size(tmp_path):
    rec = run("profile_ensemble", "--json", *TINY, "--realizations", 2, "--calls", 1, "--top", 3, cwd=tmp_path)
    assert rec["kernels"] and {"kernel", "ms_per_call", "runs_per_call"} <= set(rec["kernels"][0]) and rec["wall_s"] > 0
    # The kernels traced back to their source: the step loop is the fused solver's, and the
    # fold's crossing counts are the statistics', so the solve's share is neither 0 nor 1.
    sources = {r["source"] for r in rec["by_source"]}
    assert "wecjax/fused/loop.py:_grouped_attempts" in sources and "wecjax/crossings.py:hard_crossings" in sources, sources
    assert 0 < rec["fused_solve_share"] < 1


@pytest.mark.slow
def test_site_study_at_a_tiny_size(tmp_path):
    rec = run("site_study", "--json", *TINY, "--sea-states", 2, "--realizations", 1, cwd=tmp_path)
    assert rec["n_sea_states"] == 2 and rec["n_failed"] == 0 and rec["wall_seconds"] > 0 and "first_sea_state_seconds" in rec


@pytest.mark.slow
def test_site_gradient_at_a_tiny_size(tmp_path):
    rec = run(
        "site_gradient", "--json", "--duration", 50, "--sea-states", 1, "--realizations", 1, "--parameters", 1, "--modes", "forward", "--repeats", 1,
        cwd=tmp_path,
    )  # fmt: skip
    row = rec["rows"][0]
    assert row["n_parameters"] == 1 and row["forward_over_objective"] > 0
