"""The fused solver's methods: Kvaerno's ESDIRKs (diffrax's own tableaus) and two Rosenbrock
methods (:class:`wecjax.solvers.RosenbrockTableau`)."""

from __future__ import annotations

import diffrax
import numpy as np

from ..solvers import Rodas3, Ros3p

# Rosenbrock methods: one Jacobian, one inverse and s mat-vecs a step, no iterations.
ROSENBROCK = {"rodas3": Rodas3.tableau, "ros3p": Ros3p.tableau}

# Kvaerno's (2004) 3/2 and 4/3 ESDIRKs, with the order of each: explicit first stage, one
# diagonal coefficient, stiffly accurate (the solution is the last stage), L-stable.
ESDIRK = {"kvaerno3": (diffrax.Kvaerno3.tableau, 3), "kvaerno4": (diffrax.Kvaerno4.tableau, 4)}
for _tab, _ in ESDIRK.values():
    assert np.allclose(_tab.a_diagonal[1:], _tab.a_diagonal[1]) and _tab.a_diagonal[0] == 0
    assert np.allclose(_tab.b_sol, [*_tab.a_lower[-1], _tab.a_diagonal[1]])


def order(method: str) -> int:
    """The order of ``method``'s solution (its error estimate is one lower)."""
    return ESDIRK[method][1] if method in ESDIRK else 3


def diagonal(method: str) -> float:
    """An ESDIRK's diagonal coefficient gamma (the iteration matrix is I - h gamma J)."""
    return float(ESDIRK[method][0].a_diagonal[1])


def inner_stages(method: str) -> int:
    """How many implicit stages a step has before its last (which is the step's end): what the
    reverse pass's record keeps besides the end; 0 for a Rosenbrock method, whose stages are
    linear solves."""
    return 0 if method in ROSENBROCK else len(ESDIRK[method][0].b_sol) - 2
