"""jaxcomposite: differentiable simulator of dense soft composites near jamming.

Hertzian particles embedded in a Voronoi spring-network matrix, prepared with
structural memory, sheared quasi-statically, with exact linear-response moduli.

Importing the package turns on float64 (``jax_enable_x64``): all mechanics is float64.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from importlib.metadata import PackageNotFoundError as _PNF
from importlib.metadata import version as _version

try:
    __version__ = _version("jaxcomposite")
except _PNF:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"

from ._state import State as State
from ._state import check_float64 as check_float64
from ._state import make_state as make_state
