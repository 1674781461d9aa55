"""Videos and Meshcat recordings of episodes (shared by simulate and evaluate)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

RECORDING_FPS = 30.0


def write_video(frames: np.ndarray, path: Path, fps: float) -> None:
    """MP4 (mp4v) of (T, H, W, 3) RGB frames, upscaled to at least 240 px for viewing."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames.shape[1:3]
    scale = max(1, int(np.ceil(240 / h)))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                             (w * scale, h * scale))
    if not writer.isOpened():
        raise OSError(f"cannot write video {path}")
    for frame in frames:
        big = cv2.resize(frame, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        writer.write(cv2.cvtColor(big, cv2.COLOR_RGB2BGR))
    writer.release()


def start_recording(meshcat) -> None:
    meshcat.StartRecording(frames_per_second=RECORDING_FPS)


def save_recording(meshcat, path: Path) -> None:
    """Stops the Meshcat recording and writes it as a self-contained HTML animation."""
    meshcat.StopRecording()
    meshcat.PublishRecording()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())


def work_area(scenario) -> np.ndarray:
    """Centre of the task's work area in the world: the mean of the fixed parts' positions
    and the active arms' start tcp positions."""
    points = [np.asarray(arm.initial_tcp_position, float) for arm in scenario.arms if arm.active]
    points += [np.asarray(obj.position, float) for obj in scenario.objects.values()
               if obj.mounting == "fixed"]
    return np.mean(points, axis=0)


# The default Meshcat view: from the front of the cell (+x, where the front camera stands),
# a little above, this far from the work area [m] (tool, part and grippers fill the page).
MESHCAT_VIEW_OFFSET = (0.42, 0.0, 0.22)


def aim_meshcat_at_task(meshcat, scenario) -> None:
    """Points Meshcat's camera (live and in recordings) at the task's work area from the
    front, close; a user can still orbit away."""
    target = work_area(scenario)
    meshcat.SetCameraPose(target + np.asarray(MESHCAT_VIEW_OFFSET), target)
