"""The wecjax command line."""

import json

import numpy as np
import pytest

from wecjax.cli import main


def test_table1_json(capsys):
    assert main(["table1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["L"] for r in rows] == [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
    assert set(rows[0]) == {"L", "D", "X_min", "K_min", "omega_min"}
    ref = rows[3]  # the paper's L = 2.5 m row
    assert ref["X_min"] == pytest.approx(-0.1795, abs=5e-5)
    assert ref["K_min"] == pytest.approx(1.4002e7, abs=5e2)
    assert ref["omega_min"] == pytest.approx(6.04, abs=5e-3)


def test_config_json_has_units_and_sources(capsys):
    assert main(["config", "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert table["oil.bulk_modulus"]["unit"] == "Pa"
    assert table["cylinder.diameter"]["value"] == pytest.approx(0.16)
    assert all(entry["source"] for entry in table.values())


@pytest.mark.slow
def test_simulate_json_and_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "--duration", "4", "--realizations", "2", "--save-dt", "0.5", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("max_abs_X", "mean_cylinder_pressure", "num_steps", "wall_seconds", "solver_result"):
        assert key in summary
    assert summary["solver_result"] == "successful"
    assert summary["n_realizations"] == 2 and summary["num_steps"] > 0
    assert 1e6 < summary["mean_cylinder_pressure"] < 3e7
    assert (out / "trajectories.nc").stat().st_size > 0 and (out / "motion.png").stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())["max_abs_X"] == summary["max_abs_X"]


@pytest.mark.parametrize(
    "argv, names",
    [
        (["--volume", "-0.1"], "cylinder.volume"),
        (["--set", "end_stop.x_end=2.5"], "end_stop.x_end"),
        (["--hs", "0"], "hs"),
        (["--hs", "-2"], "hs"),
        (["--set", "hp.precharge_pressure=3e7"], "hp.precharge_pressure"),
        (["--set", "oil.bulk_modulus=-1"], "oil.bulk_modulus"),
        (["--set", "motor.nothing=1"], "motor.nothing"),
        (["--set", "cylinder.half_length=abc"], "cylinder.half_length"),
        (["--length", "0.1"], "end_stop_margin"),
    ],
)
def test_bad_input_is_a_clear_error(argv, names, capsys):
    assert main(["simulate", "--duration", "1", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wecjax: error:") and names in err and "Traceback" not in err


def test_nan_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--hs", "nan"])
    assert exc.value.code == 2
    assert "--hs must be finite" in capsys.readouterr().err


# The `wecjax run` tests of 2 realizations x 20 s, compressible only, compile one program: on one
# pytest-xdist worker (--dist loadgroup) it is traced and compiled once.
_TINY_RUN = pytest.mark.xdist_group("tiny_run")


@_TINY_RUN
@pytest.mark.slow
def test_run_with_a_toml_config(tmp_path, capsys):
    cfg = tmp_path / "study.toml"
    cfg.write_text('realizations = 2\nbatch = 2\nduration = 20.0\nt_start = 10.0\nchunk = 10.0\n[parameters]\n"motor.generator_damping" = 25.0\n')
    out = tmp_path / "run"
    assert main(["run", "--config", str(cfg), "--out", str(out), "--no-incompressible", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_realizations"] == 2 and summary["statistics_window"] == [10.0, 20.0]
    study = json.loads((out / "study.json").read_text())
    assert study["settings"]["overrides"] == [["motor.generator_damping", 25.0]]
    # A different setting in the same folder is refused, not mixed in.
    assert main(["run", "--config", str(cfg), "--out", str(out), "--no-incompressible", "--seed", "3"]) == 2
    assert "other settings" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, names",
    [('hs = "big"\n', ["hs", "bad.toml"]), ('[parameters]\n"motor.generator_damping" = "x"\n', ["parameters.motor.generator_damping", "bad.toml"])],
)
def test_run_names_the_key_and_file_of_a_bad_config_value(text, names, tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "o"
    assert main(["run", "--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wecjax: error:") and all(n in err for n in names) and "Traceback" not in err
    assert not out.exists()  # nothing written


def test_run_rejects_unknown_config_keys(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("realisations = 2\n")
    assert main(["run", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "realisations" in capsys.readouterr().err


@pytest.mark.slow
def test_optimise_json(capsys):
    argv = ["optimise", "--iterations", "1", "--realizations", "1", "--duration", "20", "--t-start", "10", "--chunk", "10", "--json", "--gradient", "forward"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert [h["iteration"] for h in result["history"]] == [0, 1]
    assert all("objective" in h for h in result["history"])
    for key in ("bore_wear_peak", "ring_wear_rate", "mean_power"):
        assert np.isfinite(result[key]) and np.isfinite(result["reference"][key])
    every = {"cylinder.half_length", "cylinder.volume", "cylinder.area_ratio", "valve.diameter", "motor.generator_damping"}
    assert set(result["design"]) == set(result["reference_design"]) == every | {"hp.precharge_pressure", "hp.gas_volume"}
    assert result["settings"]["solver"] == "fused"  # the default: forward-mode gradients through the fused solver


@pytest.mark.parametrize("flag", ["--devices", "--workers"])
def test_run_refuses_a_negative_device_or_worker_count(flag, tmp_path, capsys):
    assert main(["run", flag, "-1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wecjax: error:") and flag in err
    assert not (tmp_path / "o").exists()  # refused before any work


def test_compilation_cache_folder_from_the_environment(tmp_path):
    from wecjax.cli import compilation_cache_dir

    assert compilation_cache_dir({"WECJAX_COMPILE_CACHE": str(tmp_path)}) == str(tmp_path)
    for off in ("off", "0", "", "OFF"):
        assert compilation_cache_dir({"WECJAX_COMPILE_CACHE": off}) is None
    assert compilation_cache_dir({"JAX_COMPILATION_CACHE_DIR": "/elsewhere"}) is None  # left to JAX
    assert compilation_cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == str(tmp_path / "wecjax" / "xla")


def test_loop_kernels_are_asked_for_unless_turned_off():
    from wecjax.cli import loop_kernels_wanted

    assert loop_kernels_wanted({}) and loop_kernels_wanted({"WECJAX_LOOP_KERNELS": "on"})
    for off in ("off", "0", "", "no", "OFF"):
        assert not loop_kernels_wanted({"WECJAX_LOOP_KERNELS": off})


@pytest.mark.slow
def test_the_command_fills_and_reuses_its_compilation_cache(tmp_path):
    """A fresh process writes its compiled programs into WECJAX_COMPILE_CACHE, and a second one
    gives the same output from it (every compile cached here, however short)."""
    import os
    import subprocess
    import sys

    cache = tmp_path / "xla"
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(WECJAX_COMPILE_CACHE=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")

    def run():
        return subprocess.run([sys.executable, "-m", "wecjax.cli", "table1", "--json"], env=env, capture_output=True, text=True, timeout=300, check=True).stdout

    first = run()
    entries = sorted(p.name for p in cache.iterdir())
    assert entries, "nothing was cached"
    assert run() == first
    assert sorted(p.name for p in cache.iterdir()) == entries  # the second process compiled nothing new


def test_the_paper_preset_is_the_recorded_fit():
    """The shipped preset is experiments/paper_fit.py's recorded result (3 significant digits)."""
    from pathlib import Path

    from wecjax.presets import preset

    record = json.loads((Path(__file__).resolve().parents[1] / "experiments/records/paper_fit/fit.json").read_text())
    fitted = {
        **record["parameters"],
        "hp.precharge_pressure": record["accumulator"]["precharge_pressure"],
        "hp.initial_pressure": record["accumulator"]["initial_pressure"],
    }
    shipped = preset("paper")
    assert set(shipped) == set(fitted)
    for path, value in fitted.items():
        assert shipped[path] == pytest.approx(value, rel=5e-3), path


def test_config_with_a_preset_names_where_each_value_comes_from(capsys):
    assert main(["config", "--json", "--preset", "paper", "--set", "oil.bulk_modulus=1.2e9"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert table["motor.generator_damping"]["value"] == 189.0
    assert "preset 'paper'" in table["motor.generator_damping"]["source"]
    assert table["oil.bulk_modulus"]["value"] == 1.2e9  # --set wins over the preset
    assert table["oil.bulk_modulus"]["source"] == "set on the command line"
    with pytest.raises(SystemExit) as exc:
        main(["config", "--preset", "nope"])
    assert exc.value.code == 2 and "nope" in capsys.readouterr().err


@_TINY_RUN
@pytest.mark.slow
def test_run_applies_the_preset_then_the_config_file_then_set(tmp_path, capsys):
    cfg = tmp_path / "study.toml"
    cfg.write_text(
        'realizations = 2\nbatch = 2\nduration = 20.0\nt_start = 10.0\nchunk = 10.0\n[parameters]\n"oil.bulk_modulus" = 1.2e9\n"hp.gas_volume" = 4.0\n'
    )
    out = tmp_path / "run"
    assert main(["run", "--preset", "paper", "--config", str(cfg), "--set", "hp.gas_volume=5", "--out", str(out), "--no-incompressible", "--json"]) == 0
    capsys.readouterr()
    overrides = dict(json.loads((out / "study.json").read_text())["settings"]["overrides"])
    assert overrides["motor.generator_damping"] == 189.0  # the preset's
    assert overrides["oil.bulk_modulus"] == 1.2e9  # the file's, over the preset's
    assert overrides["hp.gas_volume"] == 5.0  # --set's, over the file's


@_TINY_RUN
@pytest.mark.slow
def test_run_takes_a_jonswap_sea(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        main(
            [
                "run",
                "--spectrum",
                "jonswap",
                "--gamma",
                "2.0",
                "--realizations",
                "2",
                "--batch",
                "2",
                "--duration",
                "20",
                "--t-start",
                "10",
                "--chunk",
                "10",
                "--no-incompressible",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["sea_state"] == {"hs": 4.25, "tp": 9.5, "spectrum": "jonswap", "gamma": 2.0}
    assert main(["run", "--spectrum", "jonswap", "--gamma", "0.5", "--out", str(tmp_path / "o")]) == 2
    assert "gamma" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_the_command_defaults_are_the_reference_machine(capsys):
    # wecjax.defaults stays free of JAX (for a fast --help), so it cannot read wecjax.config:
    # the cylinder it names and the help texts must agree with the reference machine's.
    import wecjax
    from wecjax import defaults
    from wecjax.config import PAPER, REFERENCE_VOLUME

    params = wecjax.reference_config()
    assert defaults.RUN["length"] == PAPER["half_length"] == float(params.cylinder.half_length)
    assert float(params.cylinder.volume) == REFERENCE_VOLUME
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default {PAPER['half_length']:g})" in text and f"(default {REFERENCE_VOLUME:.6f}," in text
