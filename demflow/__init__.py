"""demflow: discrete element method for frictional, visco-elastic spheres.

All quantities are in SI units: metres, kilograms, seconds, newtons, pascals.
"""

__version__ = "0.1.0"

from .api import Sim, load  # noqa: E402  (the scripting interface; heavy imports are lazy)

__all__ = ["Sim", "load", "__version__"]
