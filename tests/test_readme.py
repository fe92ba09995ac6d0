"""Every code block of the README runs: the Python example as written, the fresh-machine commands
as CI runs them (the test command is .ci/run's, the main job at a tiny size)."""

import re
from pathlib import Path

import pytest

from wecjax.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```(\w*)\n(.*?)```", README, re.S)


def test_the_readme_has_the_two_commands_and_an_example():
    kinds = [kind for kind, _ in BLOCKS]
    assert kinds.count("python") == 1 and kinds.count("") == 2


@pytest.mark.slow
def test_the_python_example_runs():
    (code,) = [text for kind, text in BLOCKS if kind == "python"]
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 - the README's own example
    x = namespace["x"]
    assert x.shape[0] == 8 and float(abs(x).max()) > 0.1  # eight realizations that move


def test_the_test_command_is_the_one_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text()
    commands = [text.strip() for kind, text in BLOCKS if kind == ""]
    assert any("pytest" in c for c in commands)
    for c in commands:
        if "pytest" in c:
            assert c in ci, "the README's test command must be exactly the one .ci/run runs"


def test_every_subpackage_is_installed():
    # pyproject.toml lists the packages a wheel holds; a subpackage missing from the list would
    # work from this checkout's editable install and be absent from a built one.
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    code = {".".join(f.parent.relative_to(ROOT).parts) for f in (ROOT / "wecjax").rglob("*.py")}
    assert code <= listed, f"not in pyproject.toml's packages: {sorted(code - listed)}"
    assert all((ROOT / name.replace(".", "/")).is_dir() for name in listed)


@pytest.mark.slow
def test_the_main_job_command_runs(tmp_path, capsys):
    commands = [text.strip() for kind, text in BLOCKS if kind == ""]
    (job,) = [c for c in commands if "wecjax " in c]
    install, _, command = job.partition(" && ")
    assert install.startswith("pip install -e .")
    argv = command.split()
    assert argv[0] == "wecjax"
    # As written, at a tiny size (the README's defaults are the full study).
    tiny = ["--realizations", "2", "--batch", "2", "--duration", "20", "--t-start", "10", "--chunk", "10", "--out", str(tmp_path)]
    assert main(argv[1:] + tiny) == 0
    assert (tmp_path / "summary.json").exists()
