"""A catalogue of bad inputs, walked through every command: each ends with exit status 2 and one
line naming what is wrong, with no traceback, and writes nothing."""

import os

import pytest

from wecjax.cli import main

BAD_TOML = 'hs = "big"\n'
BAD_CSV = "Hm0,Te,weights\n1.0,seven,1\n"
BAD_NDBC = "#YY  MM DD hh mm  .02  .03\n2019 02 06 00 40 1.0\n"

CATALOGUE = [
    (["run", "--set", "cylinder.half_length=abc"], "cylinder.half_length must be a number"),
    (["run", "--set", "nope.x=1"], "unknown parameter 'nope.x'"),
    (["run", "--length", "0.1"], "end_stop_margin"),
    (["run", "--realizations", "0"], "realizations"),
    (["run", "--config", "bad.toml"], "hs in bad.toml"),
    (["run", "--preset", "nope"], "invalid choice: 'nope'"),
    (["run", "--spectrum", "jonswap", "--gamma", "0.5"], "gamma"),
    (["simulate", "--hs", "nan"], "--hs must be finite"),
    (["simulate", "--set", "oil.bulk_modulus=-1"], "bulk_modulus"),
    (["config", "--body", "missing.nc"], "missing.nc: no such file"),
    (["config", "--drop-frequencies", "irregular"], "apply to --body"),
    (["table1", "--set", "oil.bulk_modulus=-1"], "oil.bulk_modulus must be positive"),
    (["site", "--sea-states", "missing.csv"], "cannot read missing.csv"),
    (["site", "--sea-states", "bad.csv"], "bad.csv, line 2"),
    (["site", "--ndbc", "bad.txt"], "bad.txt, line 2"),
    (["site", "--sea-states", "bad.csv", "--gamma", "0.5"], "--gamma must be >= 1"),
    (["site"], "one of the arguments --sea-states --scatter --ndbc is required"),
    (["optimise", "--elasticities"], "need a site"),
    (["optimise", "--realizations", "0"], "--realizations >= 1"),
]


@pytest.mark.parametrize("argv, names", CATALOGUE, ids=[" ".join(a) for a, _ in CATALOGUE])
def test_a_bad_input_is_one_line_exit_2_and_writes_nothing(argv, names, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.toml").write_text(BAD_TOML)
    (tmp_path / "bad.csv").write_text(BAD_CSV)
    (tmp_path / "bad.txt").write_text(BAD_NDBC)
    before = sorted(os.listdir(tmp_path))
    out = ["--out", str(tmp_path / "out")] if argv[0] in ("run", "site", "optimise") else []
    try:
        code = main(argv + out)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert "error:" in last and names in last, err
    assert sorted(os.listdir(tmp_path)) == before  # nothing written
