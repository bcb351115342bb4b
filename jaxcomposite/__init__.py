"""jaxcomposite: differentiable simulator of dense soft composites near jamming.

Hertzian particles embedded in a Voronoi spring-network matrix, prepared with
structural memory, sheared quasi-statically, with exact linear-response moduli.

Importing the package turns on float64 (``jax_enable_x64``): all mechanics is float64.
It also runs CPU computations synchronously (``jax_cpu_enable_async_dispatch = False``;
effective when the package is imported before the first computation - importing jax_md
runs one): with asynchronous dispatch, long N = 512 scans whose Newton stage calls the
sparse host solver (a ``pure_callback`` inside ``while_loop``) hung 3 times in 16 curves
(each at the first step of a packing's third curve), every XLA thread idle and the
dispatch worker waiting for an input that never became ready - the hang of
jax-ml/jax#25861 (open), whose workaround this is. Each step is one large jitted
computation, so little overlap is given up (not measured).
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)
_jax.config.update("jax_cpu_enable_async_dispatch", False)


def _cache_from_env() -> None:
    """Opt-in persistent XLA compilation cache: set JAXCOMPOSITE_CACHE to a directory."""
    import os

    path = os.environ.get("JAXCOMPOSITE_CACHE", "")
    if path and path.lower() not in ("0", "off", "none"):
        os.makedirs(path, exist_ok=True)
        _jax.config.update("jax_compilation_cache_dir", path)
        _jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


_cache_from_env()

from importlib.metadata import PackageNotFoundError as _PNF
from importlib.metadata import version as _version

try:
    __version__ = _version("jaxcomposite")
except _PNF:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"

from ._state import State as State
from ._state import check_float64 as check_float64
from ._state import make_state as make_state

from . import analysis as analysis
from . import cell as cell
from . import energy as energy
from . import io as io
from . import neighbors as neighbors
from . import prepare as prepare
from . import protocols as protocols
from . import relax as relax_module
from . import response as response_module
from .cell import deform as deform
from .cell import packing_fraction as packing_fraction
from .cell import pure_shear as pure_shear_matrix
from .cell import shear as shear
from .cell import simple_shear as simple_shear_matrix
from .contacts import contact_info as contact_info
from .energy import Pairs as Pairs
from .energy import energy as total_energy
from .io import load_state as load_state
from .io import open_results as open_results
from .io import write_state as write_state
from .measure import measure as measure
from .neighbors import all_pairs as all_pairs
from .neighbors import allocate as allocate_neighbors
from .protocols import Context as Context
from .protocols import shear_curve as shear_curve
from .relax import RelaxInfo as RelaxInfo
from .relax import RelaxParams as RelaxParams
from .relax import relax as relax
from .response import Response as Response
from .response import response as response
from .prepare.cure import cure as cure
