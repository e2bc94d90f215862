"""Scenes: YAML in, frozen validated objects out."""

from .load import load_scene, parse_scene
from .schema import Scene

__all__ = ["Scene", "load_scene", "parse_scene"]
