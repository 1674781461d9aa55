"""Geometry that shows task state to the cameras and Meshcat (never to contact)."""

from __future__ import annotations

from pydrake.geometry import Box, GeometryInstance, IllustrationProperties, PerceptionProperties, Rgba


def colored_box(X_WB, size, name: str, rgb) -> GeometryInstance:
    """A box with illustration and perception roles only, in colour `rgb`."""
    instance = GeometryInstance(X_WB, Box(*size), name)
    color = Rgba(*rgb, 1.0)
    perception = PerceptionProperties()
    perception.AddProperty("phong", "diffuse", color)
    instance.set_perception_properties(perception)
    illustration = IllustrationProperties()
    illustration.AddProperty("phong", "diffuse", color)
    instance.set_illustration_properties(illustration)
    return instance
