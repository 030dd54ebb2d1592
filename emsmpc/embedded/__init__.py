"""A controller's real-time step as generated C, for a target without Python.

:mod:`~emsmpc.embedded.step_functions` builds, from an RTI controller, the step's
generated parts (the stage data, the output map and its inverse) and its QP's
constants; :mod:`~emsmpc.embedded.c_step` writes them with the hand-written C step (the
API, HPIPM's condensing, LAPACK, DAQP or HPIPM's interior point) and a timing harness,
compiles them and calls the library from Python; :mod:`~emsmpc.embedded.libraries`
picks the HPIPM, BLASFEO and LAPACK builds it links (the processor-tuned ones where
installed); :mod:`~emsmpc.embedded.loader` loads a step beside another HPIPM;
:mod:`~emsmpc.embedded.replay` records a Python controller's inputs and replays them
through the harness.
"""

from emsmpc.embedded.c_step import STATUS, BuiltStep, CStep, build, write_sources
from emsmpc.embedded.libraries import Libraries
from emsmpc.embedded.step_functions import StepDims, StepFunctions

__all__ = ["STATUS", "BuiltStep", "CStep", "Libraries", "StepDims", "StepFunctions", "build",
           "write_sources"]
