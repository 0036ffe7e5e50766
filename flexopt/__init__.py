"""flexopt: optimization-based trajectory design for flexible robot manipulators."""

from flexopt.arm import IST_ARM, ArmParameters, FlexibleArm, preset
from flexopt.errors import (FlexoptError, InvalidInputError, NoSolutionError, SimulationDivergedError,
                            SingularConditionsError, SolverError)
from flexopt.simulate import JointPD, SampledTorque, SimulationResult, simulate
from flexopt.status import Status

__version__ = "0.1.0"

__all__ = [
    "ArmParameters",
    "IST_ARM",
    "FlexibleArm",
    "preset",
    "simulate",
    "SimulationResult",
    "SampledTorque",
    "JointPD",
    "Status",
    "FlexoptError",
    "InvalidInputError",
    "NoSolutionError",
    "SolverError",
    "SingularConditionsError",
    "SimulationDivergedError",
]
