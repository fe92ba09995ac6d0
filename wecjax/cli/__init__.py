"""The ``wecjax`` command: parses, reports, never computes physics itself.

One module per command (``run``, ``site``, ``simulate``, ``optimise``; ``table1`` and ``config``
in ``paper``), each holding its options beside the function that runs it; ``_inputs`` what they
share, ``_setup`` the process state set before a command runs. Bad input ends with a one-line
``wecjax: error: ...`` naming the parameter and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from . import optimise, paper, run, simulate, site
from ._inputs import UsageError
from ._setup import compilation_cache_dir, loop_kernels_wanted, setup_jax
from .paper import TABLE1_LENGTHS

__all__ = ["TABLE1_LENGTHS", "UsageError", "build_parser", "compilation_cache_dir", "loop_kernels_wanted", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The ``wecjax`` parser, each subcommand's from its own module."""
    p = argparse.ArgumentParser(prog="wecjax", description="Heaving-buoy WEC with a compressible hydraulic PTO: simulation and wear.")
    sub = p.add_subparsers(dest="command", required=True)
    paper.add_parsers(sub)
    simulate.add_parser(sub)
    run.add_parser(sub)
    site.add_parser(sub)
    optimise.add_parser(sub)
    return p


def main(argv=None) -> int:
    """Run the ``wecjax`` command line ``argv`` (default ``sys.argv[1:]``); its exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from ..params import ParameterError

    try:
        setup_jax(args)
        return args.func(args)
    except (UsageError, ParameterError, ValueError) as err:
        print(f"wecjax: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. piped into head
        return 0
