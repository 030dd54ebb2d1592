"""emsmpc: optimal control and MPC of electrical muscle stimulation for the lower limb.

Data flows one way: ``models`` -> ``ocp`` -> ``controllers`` -> ``sim`` ->
``io`` / CLI / benchmarks. See the README and docs in each subpackage.
"""

from emsmpc.errors import ConfigError, EmsmpcError, ModelError, SubjectError

__version__ = "0.1.0"

__all__ = ["ConfigError", "EmsmpcError", "ModelError", "SubjectError", "__version__"]
