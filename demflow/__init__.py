"""demflow: discrete element method for frictional, visco-elastic spheres.

All quantities are in SI units: metres, kilograms, seconds, newtons, pascals.
"""

__version__ = "0.1.0"
