"""wecjax: a differentiable, vectorised JAX simulator of a heaving-buoy wave energy converter
with a compressible hydraulic power take-off, for piston-ring and cylinder-bore wear.

wecjax needs float64: call ``jax.config.update("jax_enable_x64", True)`` first (it does not
change global JAX configuration itself; :func:`simulate` refuses to run without it).
"""

from . import crossings as crossings, montecarlo as montecarlo, spectra as spectra, wear as wear
from . import blocked as blocked, design as design, study as study
from . import ndbc as ndbc, presets as presets, seastates as seastates, site as site, site_design as site_design
from . import (
    adjoint as adjoint,
    fused as fused,
    observables as observables,
    hydro as hydro,
    pto as pto,
    radiation as radiation,
    solvers as solvers,
    waves as waves,
)
from .config import (
    PAPER as PAPER,
    BodyFile as BodyFile,
    cylinder_variant as cylinder_variant,
    make_body as make_body,
    reference_config as reference_config,
    to_dict as to_dict,
)
from .hydro import HydroCoefficients as HydroCoefficients, from_capytaine as from_capytaine, hemisphere as hemisphere
from .model import (
    AbstractModel as AbstractModel,
    Compressible as Compressible,
    CompressibleAsPrinted as CompressibleAsPrinted,
    CompressibleValveDynamics as CompressibleValveDynamics,
    Incompressible as Incompressible,
    LinearDamper as LinearDamper,
)
from .params import (
    WEC as WEC,
    Accumulator as Accumulator,
    Body as Body,
    CheckValve as CheckValve,
    Cylinder as Cylinder,
    EndStop as EndStop,
    Friction as Friction,
    MotorGenerator as MotorGenerator,
    Oil as Oil,
    ParameterError as ParameterError,
    validate as validate,
)
from .radiation import RadiationStateSpace as RadiationStateSpace, fit_state_space as fit_state_space, retardation_kernel as retardation_kernel
from .adjoint import ReplayAdjoint as ReplayAdjoint
from .results import SimulationResult as SimulationResult
from .simulate import (
    SimulationError as SimulationError,
    Solution as Solution,
    sea_excitation as sea_excitation,
    simulate as simulate,
)
from .waves import MeasuredSea as MeasuredSea, SeaState as SeaState, bretschneider as bretschneider, jonswap as jonswap, realize as realize

__version__ = "0.1.0"

__all__ = [
    "crossings",
    "montecarlo",
    "spectra",
    "wear",
    "blocked",
    "design",
    "study",
    "ndbc",
    "presets",
    "seastates",
    "site",
    "site_design",
    "adjoint",
    "fused",
    "observables",
    "hydro",
    "pto",
    "radiation",
    "solvers",
    "waves",
    "PAPER",
    "BodyFile",
    "cylinder_variant",
    "make_body",
    "reference_config",
    "to_dict",
    "HydroCoefficients",
    "from_capytaine",
    "hemisphere",
    "AbstractModel",
    "Compressible",
    "CompressibleAsPrinted",
    "CompressibleValveDynamics",
    "Incompressible",
    "LinearDamper",
    "WEC",
    "Accumulator",
    "Body",
    "CheckValve",
    "Cylinder",
    "EndStop",
    "Friction",
    "MotorGenerator",
    "Oil",
    "ParameterError",
    "validate",
    "RadiationStateSpace",
    "fit_state_space",
    "retardation_kernel",
    "ReplayAdjoint",
    "SimulationError",
    "SimulationResult",
    "Solution",
    "sea_excitation",
    "simulate",
    "MeasuredSea",
    "SeaState",
    "bretschneider",
    "jonswap",
    "realize",
]
