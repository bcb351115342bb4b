"""Import the two jax-md modules we use (``smap``, ``minimize``) without its package init.

``import jax_md`` executes ``jax_md/__init__.py``, which imports every submodule; its
``rigid_body`` module alone costs ~7 s of eager JAX work at import on a 2-core CPU, for
code this package never calls. If jax_md has not been imported yet, we register a
lazy package object for it (PEP 562 ``__getattr__``: any ``jax_md.<name>`` attribute
imports that submodule on first access), so ``import jax_md; jax_md.energy`` and
``from jax_md import elasticity`` keep working for users. If jax_md is already imported,
nothing is changed.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types


def _lazy_package() -> None:
    if "jax_md" in sys.modules:
        return
    spec = importlib.util.find_spec("jax_md")
    if spec is None or spec.submodule_search_locations is None:  # pragma: no cover
        raise ImportError("jaxcomposite needs jax-md (pip install jax-md)")
    pkg = types.ModuleType("jax_md")
    pkg.__path__ = list(spec.submodule_search_locations)
    pkg.__spec__ = spec
    pkg.__file__ = spec.origin
    pkg.__package__ = "jax_md"

    def __getattr__(name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        return importlib.import_module(f"jax_md.{name}")

    pkg.__getattr__ = __getattr__
    sys.modules["jax_md"] = pkg


_lazy_package()

from jax_md import minimize as minimize  # noqa: E402
from jax_md import smap as smap  # noqa: E402
