import importlib.machinery
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def test_no_benchmark_script_shadows_a_module():
    # The benchmarks run their children with the benchmarks folder first on PYTHONPATH
    # (_harness.run_child), and a script run as `python benchmarks/x.py` has it first on
    # sys.path: a script named like a module would be imported in its place. benchmarks/
    # distributed.py did that to Dask's `distributed` (dask.distributed re-exports it), so every
    # Dask configuration of that script failed from 2026-12-18 until it was renamed scaling.py.
    path = [p for p in sys.path if Path(p or ".").resolve() != BENCHMARKS]
    scripts = sorted(p.stem for p in BENCHMARKS.glob("*.py"))
    assert "throughput" in scripts and "scaling" in scripts  # the folder was found
    shadowing = [s for s in scripts if s in sys.stdlib_module_names or importlib.machinery.PathFinder.find_spec(s, path)]
    assert not shadowing, f"benchmarks/ scripts named like importable modules: {shadowing}"
