"""A controller's real-time step as generated C, for a target without Python.

:mod:`~emsmpc.embedded.step_functions` builds the RTI step's CasADi Functions (the
preparation, the feedback, the expansion, the output map) from a controller;
:mod:`~emsmpc.embedded.c_step` writes them as C with the step's API and a timing
harness, compiles them against DAQP and calls the library from Python.
"""

from emsmpc.embedded.c_step import STATUS, BuiltStep, CStep, build, write_sources
from emsmpc.embedded.step_functions import StepDims, StepFunctions

__all__ = ["STATUS", "BuiltStep", "CStep", "StepDims", "StepFunctions", "build",
           "write_sources"]
