"""Shared set-up for the paper-reproduction scripts: float64, output folder, plotting backend."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", default=os.environ.get("WECJAX_OUT", "results"), help="output folder for figures")
    return p


def outdir(path: str) -> Path:
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    return out


def compare(label: str, ours: float, paper: float, unit: str = "") -> str:
    rel = (ours - paper) / paper if paper else float("nan")
    return f"{label:<34s} ours {ours:>12.5g} {unit:<6s} paper {paper:>12.5g} {unit:<6s} ({rel:+.1%})"
