"""What is done to a state: quasi-static steps and paths (compression, pure shear, pre-shear,
cyclic training, the shear curve), the tangent predictor, the adaptive strain schedule, batched
curves over samples and kappa_m, the jamming search, and one-call measurement of a state.
"""


from ._batch import BATCH_AXIS as BATCH_AXIS
from ._batch import batch_neighbors as batch_neighbors
from ._batch import common_grid as common_grid
from ._batch import pad_springs as pad_springs
from ._batch import shard as shard
from ._batch import shear_curves as shear_curves
from ._batch import stack as stack
from ._batch import unstack as unstack
from ._batch import with_kappas as with_kappas
from ._curve import measure_point as measure_point
from ._schedule import Schedule as Schedule
from ._curve import shear_curve_host as shear_curve_host
from ._jamming import jamming_density as jamming_density
from ._jamming import JammingPoint as JammingPoint
from ._jamming import shear_jamming_strain as shear_jamming_strain
from ._measure import measure as measure
from ._measure import OBSERVABLE_KEYS as OBSERVABLE_KEYS
from ._measure import pairs_for as pairs_for
from ._paths import apply as apply
from ._paths import compress as compress
from ._paths import Context as Context
from ._paths import CURVE_KEYS as CURVE_KEYS
from ._paths import cyclic_training as cyclic_training
from ._paths import EXTRA_KEYS as EXTRA_KEYS
from ._paths import init_pairs as init_pairs
from ._paths import pre_shear as pre_shear
from ._paths import pure_shear as pure_shear
from ._paths import record as record
from ._paths import shear_curve as shear_curve
from ._paths import step as step
from ._predict import predicted_deform as predicted_deform
from ._predict import tangent as tangent
from ._schedule import abrupt as abrupt
from ._schedule import check_strains as check_strains
from ._schedule import log_schedule as log_schedule
from ._schedule import Refine as Refine
from ._schedule import walk as walk
