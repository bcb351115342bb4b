"""Resumable, batched parameter scans: a TOML spec, a packing cache, curves written run by run
into one result file, split into parts for several processes or hosts and merged.
"""


from ._scan import cache_path as cache_path
from ._scan import cached_packing as cached_packing
from ._spec import check_spec as check_spec
from ._spec import common_strains as common_strains
from ._scan import curves_done as curves_done
from ._spec import DEFAULTS as DEFAULTS
from ._spec import DEMO_SPEC as DEMO_SPEC
from ._spec import load_spec as load_spec
from ._scan import merge_parts as merge_parts
from ._scan import part_path as part_path
from ._scan import run_scan as run_scan
from ._spec import SCHEDULE_KEYS as SCHEDULE_KEYS
from ._spec import host_schedule as host_schedule
from ._spec import schedule_refine as schedule_refine
from ._scan import solver_context as solver_context
from ._spec import SOLVER_KEYS as SOLVER_KEYS
from ._scan import Unit as Unit
from ._scan import units as units
