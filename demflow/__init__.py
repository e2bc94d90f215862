"""demflow: discrete element method for frictional, visco-elastic spheres.

All quantities are in SI units: metres, kilograms, seconds, newtons, pascals.
"""

__version__ = "0.1.0"

from .threading_layer import prefer as _prefer_threading_layer  # noqa: E402

_prefer_threading_layer()      # before any kernel runs: see demflow.threading_layer

from .api import Sim, load  # noqa: E402  (the scripting interface; heavy imports are lazy)

__all__ = ["Sim", "load", "__version__"]
