"""The station's cameras from their configs: where each looks from, and the color and depth
render cameras of the VTK engine that the station's perception SceneGraph renders with."""

from __future__ import annotations

import numpy as np
from pydrake.geometry import (
    ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera, RenderCameraCore,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.sensors import CameraInfo

from dipcom_drake.scenario import CameraConfig

RENDERER_NAME = "vtk"


def camera_pose(cam: CameraConfig) -> RigidTransform:
    """X_PC of a camera looking from `position` at `target` (camera: +z forward, +y down)."""
    p = np.asarray(cam.position, dtype=float)
    z = np.asarray(cam.target, dtype=float) - p
    z /= np.linalg.norm(z)
    up = np.asarray(cam.up, dtype=float)
    x = np.cross(z, up)  # image right
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"camera {cam.name}: 'up' is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image down
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), p)


def _render_core(cam: CameraConfig) -> RenderCameraCore:
    info = CameraInfo(width=cam.width, height=cam.height, fov_y=np.radians(cam.fov_y_deg))
    return RenderCameraCore(RENDERER_NAME, info,
                            ClippingRange(cam.clipping_near, cam.clipping_far), RigidTransform())


def color_camera(cam: CameraConfig) -> ColorRenderCamera:
    return ColorRenderCamera(_render_core(cam), show_window=False)


def depth_camera(cam: CameraConfig) -> DepthRenderCamera:
    return DepthRenderCamera(_render_core(cam),
                             DepthRange(cam.clipping_near * 1.01, cam.clipping_far * 0.99))
