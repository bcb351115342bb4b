"""Sample preparation with structural memory (SPEC §4): sizes, hard-sphere swap Monte
Carlo, compression, training deformations, Voronoi curing."""

from .cure import voronoi_neighbors as voronoi_neighbors
from .hardsphere import HSChain as HSChain
from .hardsphere import HSDiagnostics as HSDiagnostics
from .hardsphere import count_overlaps as count_overlaps
from .hardsphere import hard_sphere_liquid as hard_sphere_liquid
from .pipeline import PrepareSpec as PrepareSpec
from .pipeline import Prepared as Prepared
from .pipeline import prepare as prepare
from .pipeline import validate as validate_spec
from .pipeline import write_prepared as write_prepared
from .sizes import cell_for_phi as cell_for_phi
from .sizes import sample_diameters as sample_diameters
