"""WindowDataset: training windows (To observation steps, Tp action steps) from one dataset.

For every step t of every selected episode (length T), one sample:

    observation steps   t-To+1 ... t-1  t            indices below 0 repeat step 0
    action steps                        t  t+1 ... t+Tp-1   indices above T-1 repeat step T-1
                                                            and are flagged in action_is_pad

    observation.images.<camera>  float32 (To, 3, H, W) in [0, 1]
    observation.state            float32 (To, 10 * n_arms)  per arm pose 9, gripper width 1
    observation.wrench           float32 (To, 6 * n_arms)   per arm force 3, torque 3
    observation.prev_action      float32 (To, 16 * n_arms)  the action of the step before each
                                                            observation step (row 0 for step 0):
                                                            what the controller was commanded
    observation.contact_clock    float32 (To, 2 * n_arms)   per arm seconds in / out of contact,
                                                            from the wrench rows
                                                            (dipcom_drake.contact_clock)
    action                       float32 (Tp, 16 * n_arms)  per arm pose 9, gripper 1, stiffness 6
    action_is_pad                bool    (Tp,)
    episode_index, frame_index   int64   ()                 which episode k and step t

Low-dimensional arrays are read once and kept in memory. Images are either read lazily, one
slice of To frames per sample, from an HDF5 handle opened per process (so DataLoader workers
started by fork or spawn each open their own), or, with ``in_memory=True``, decoded once into
one uint8 array per camera (about H W 3 bytes per frame: 2.6 GB for 40 grinding episodes at
96x96) so that ``get_batch(indices)`` gathers a whole batch with one fancy index, images as
uint8 (B, To, 3, H, W) (the policies scale uint8 images by 1/255 themselves). That is the
training path: per-sample reads, float conversion and collation cost more than the small CPU
model's step (``benchmark train``).
"""

from __future__ import annotations

import os
from typing import Sequence

import cv2
import h5py
import numpy as np
import torch

from dipcom_drake.contact_clock import contact_clock_series
from dipcom_drake.data.reader import ACTION_KEY, STATE_KEY, WRENCH_KEY, DatasetReader
from dipcom_drake.data.schema import DatasetError, DatasetSpec, episode_group_name

IMAGE_KEY_PREFIX = "observation.images."


def _to_unit_float(frames: np.ndarray) -> np.ndarray:
    """uint8 frames -> float32 in [0, 1] (numpy, not torch: torch's elementwise kernels on a
    few threads stall here)."""
    return np.divide(frames, np.float32(255.0), dtype=np.float32)


class WindowDataset(torch.utils.data.Dataset):
    """One sample per step of the selected episodes; see the module docstring for the layout.

    episodes: episode ids to use (default all); failed episodes among them are dropped unless
    include_failed. image_size: (height, width) or an int to resize frames to with cv2
    (default: the stored resolution).
    """

    def __init__(self, path: str | os.PathLike, To: int = 2, Tp: int = 48,
                 episodes: Sequence[int] | None = None,
                 image_size: int | Sequence[int] | None = None,
                 include_failed: bool = False, expected_spec: DatasetSpec | None = None,
                 in_memory: bool = False, progress: bool = False):
        if int(To) < 1 or int(Tp) < 1:
            raise ValueError(f"To and Tp must be >= 1, got To={To}, Tp={Tp}")
        self.path = os.fspath(path)
        self.To, self.Tp = int(To), int(Tp)
        with DatasetReader(self.path, expected_spec=expected_spec) as reader:
            self.spec = reader.spec
            self.episode_ids = reader.select(episodes, include_failed=include_failed)
            if not self.episode_ids:
                raise DatasetError(self.path, "no episodes selected (all failed or none given)")
            lowdim = [reader.load_lowdim(k) for k in self.episode_ids]
        self._state = [d[STATE_KEY].astype(np.float32) for d in lowdim]
        self._wrench = [d[WRENCH_KEY].astype(np.float32) for d in lowdim]
        self._action = [d[ACTION_KEY].astype(np.float32) for d in lowdim]
        # The recorded (clean) wrench rows make the clock, as PolicySystem's readings do at run
        # time; training's wrench augmentation does not reach it.
        self._clock = [contact_clock_series(w, 1.0 / self.spec.action_rate_hz) for w in self._wrench]
        self.episode_lengths = [len(a) for a in self._action]
        self._starts = np.cumsum([0] + self.episode_lengths)
        stored = self.spec.image_shape
        if image_size is None:
            self.image_size = tuple(stored)
        elif np.isscalar(image_size):
            self.image_size = (int(image_size), int(image_size))
        else:
            self.image_size = tuple(int(v) for v in image_size)
        if len(self.image_size) != 2 or min(self.image_size) < 1:
            raise ValueError(f"image_size must be (height, width) > 0, got {image_size}")
        self._resize = self.image_size != tuple(stored)
        self._h5: h5py.File | None = None
        self._h5_pid: int | None = None
        self._image_datasets: dict[tuple[int, str], h5py.Dataset] = {}
        # Flat per-step arrays for get_batch: row starts[position] + t is step t of an episode.
        self._lengths_arr = np.asarray(self.episode_lengths, dtype=np.int64)
        self._flat = {"observation.state": np.concatenate(self._state),
                      "observation.wrench": np.concatenate(self._wrench),
                      "observation.contact_clock": np.concatenate(self._clock),
                      "action": np.concatenate(self._action)}
        self._images: dict[str, np.ndarray] | None = None
        if in_memory:
            self._images = self._decode_all(progress)

    @property
    def in_memory(self) -> bool:
        return self._images is not None

    def _decode_all(self, progress: bool) -> dict[str, np.ndarray]:
        """Every frame of every selected episode, (N, 3, H, W) uint8 per camera, in step order."""
        height, width = self.image_size
        total = int(self._starts[-1])
        images = {c: np.empty((total, 3, height, width), dtype=np.uint8) for c in self.spec.cameras}
        work = [(position, k, camera) for position, k in enumerate(self.episode_ids)
                for camera in self.spec.cameras]
        if progress:
            from tqdm import tqdm

            work = tqdm(work, desc="decode frames", unit="episode-camera", dynamic_ncols=True)
        for position, k, camera in work:
            steps = np.arange(self.episode_lengths[position])
            frames = self._frames(k, camera, steps)  # (T, H, W, 3), resized if asked
            start = int(self._starts[position])
            images[camera][start:start + len(steps)] = frames.transpose(0, 3, 1, 2)
        return images

    def __len__(self) -> int:
        return int(self._starts[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """(episode id k, step t) of sample `index`."""
        position, t = self._locate(index)
        return self.episode_ids[position], t

    def sample_index(self, position: int, t):
        """The sample index (or indices, for an array `t`) of step t of the episode at
        `position` in episode_ids: the inverse of locate."""
        return int(self._starts[position]) + t

    def _locate(self, index: int) -> tuple[int, int]:
        if not 0 <= index < len(self):
            raise IndexError(f"sample {index} out of range [0, {len(self)})")
        position = int(np.searchsorted(self._starts, index, side="right")) - 1
        return position, int(index - self._starts[position])

    def window_indices(self, length: int, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(observation step indices (To,), action step indices (Tp,), action_is_pad (Tp,))."""
        obs_steps = np.maximum(np.arange(t - self.To + 1, t + 1), 0)
        action_steps = np.arange(t, t + self.Tp)
        is_pad = action_steps > length - 1
        return obs_steps, np.minimum(action_steps, length - 1), is_pad

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        index = int(index)
        if index < 0:
            index += len(self)
        position, t = self._locate(index)
        k = self.episode_ids[position]
        obs_steps, action_steps, is_pad = self.window_indices(self.episode_lengths[position], t)
        sample = {}
        for camera in self.spec.cameras:
            sample[IMAGE_KEY_PREFIX + camera] = torch.from_numpy(
                _to_unit_float(self._window_frames(position, camera, obs_steps)))
        sample["observation.state"] = torch.from_numpy(self._state[position][obs_steps])
        sample["observation.wrench"] = torch.from_numpy(self._wrench[position][obs_steps])
        sample["observation.prev_action"] = torch.from_numpy(
            self._action[position][np.maximum(obs_steps - 1, 0)])
        sample["observation.contact_clock"] = torch.from_numpy(self._clock[position][obs_steps])
        sample["action"] = torch.from_numpy(self._action[position][action_steps])
        sample["action_is_pad"] = torch.from_numpy(is_pad)
        sample["episode_index"] = torch.tensor(k, dtype=torch.int64)
        sample["frame_index"] = torch.tensor(t, dtype=torch.int64)
        return sample

    def get_batch(self, indices) -> dict[str, torch.Tensor]:
        """The samples `indices` stacked, as the DataLoader would collate them, in one gather:
        images uint8 (B, To, 3, H, W) when in memory, else float32 in [0, 1] read per sample."""
        index = np.asarray(indices, dtype=np.int64).reshape(-1)
        if index.size and (index.min() < 0 or index.max() >= len(self)):
            raise IndexError(f"samples {index.min()}..{index.max()} out of range [0, {len(self)})")
        position = np.searchsorted(self._starts, index, side="right") - 1
        t = index - self._starts[position]
        start, length = self._starts[position], self._lengths_arr[position]
        obs_rows = start[:, None] + np.maximum(t[:, None] + np.arange(1 - self.To, 1), 0)
        prev_rows = start[:, None] + np.maximum(t[:, None] + np.arange(1 - self.To, 1) - 1, 0)
        action_steps = t[:, None] + np.arange(self.Tp)
        is_pad = action_steps > (length - 1)[:, None]
        action_rows = start[:, None] + np.minimum(action_steps, (length - 1)[:, None])
        batch = {}
        for camera in self.spec.cameras:
            key = IMAGE_KEY_PREFIX + camera
            if self._images is not None:
                batch[key] = torch.from_numpy(self._images[camera][obs_rows])
            else:
                batch[key] = torch.from_numpy(_to_unit_float(np.stack([
                    self._window_frames(p, camera, rows - start_p) for p, rows, start_p
                    in zip(position, obs_rows, start)])))
        batch["observation.state"] = torch.from_numpy(self._flat["observation.state"][obs_rows])
        batch["observation.wrench"] = torch.from_numpy(self._flat["observation.wrench"][obs_rows])
        batch["observation.prev_action"] = torch.from_numpy(self._flat["action"][prev_rows])
        batch["observation.contact_clock"] = torch.from_numpy(
            self._flat["observation.contact_clock"][obs_rows])
        batch["action"] = torch.from_numpy(self._flat["action"][action_rows])
        batch["action_is_pad"] = torch.from_numpy(is_pad)
        batch["episode_index"] = torch.as_tensor(np.asarray(self.episode_ids)[position], dtype=torch.int64)
        batch["frame_index"] = torch.from_numpy(t.astype(np.int64))
        return batch

    def _window_frames(self, position: int, camera: str, steps: np.ndarray) -> np.ndarray:
        """uint8 (len(steps), 3, H, W) frames of `camera` at `steps` of the episode at
        `position`: from the in-memory array, else read from the file."""
        if self._images is not None:
            return self._images[camera][int(self._starts[position]) + steps]
        frames = self._frames(self.episode_ids[position], camera, steps)  # (T, H, W, 3)
        return frames.transpose(0, 3, 1, 2)

    # Lazy images ------------------------------------------------------------------------------
    def _frames(self, k: int, camera: str, steps: np.ndarray) -> np.ndarray:
        dataset = self._image_dataset(k, camera)
        first, last = int(steps[0]), int(steps[-1])
        try:
            block = dataset[first:last + 1]
        except OSError as e:
            raise DatasetError(self.path, f"cannot read episode {k} camera {camera} "
                                          f"steps {first}-{last}: {e}") from None
        frames = block[steps - first]
        if self._resize:
            height, width = self.image_size
            shrink = height < frames.shape[1] or width < frames.shape[2]
            interpolation = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            frames = np.stack([cv2.resize(f, (width, height), interpolation=interpolation)
                               for f in frames])
        return frames

    def _image_dataset(self, k: int, camera: str) -> h5py.Dataset:
        if self._h5 is None or self._h5_pid != os.getpid():
            # First use in this process (a fresh worker, or a forked copy): open our own handle.
            self._h5 = h5py.File(self.path, "r", locking="best-effort")
            self._h5_pid = os.getpid()
            self._image_datasets = {}
        key = (k, camera)
        if key not in self._image_datasets:
            self._image_datasets[key] = \
                self._h5["data"][episode_group_name(k)]["obs"][self.spec.image_key(camera)]
        return self._image_datasets[key]

    def __getstate__(self):
        if self._images is not None:
            raise TypeError("an in_memory WindowDataset is not sent to worker processes "
                            "(it holds every frame): use get_batch in the main process")
        state = self.__dict__.copy()
        state.update(_h5=None, _h5_pid=None, _image_datasets={})  # handles do not pickle
        return state

    def close(self) -> None:
        if self._h5 is not None and self._h5_pid == os.getpid():
            self._h5.close()
        self._h5, self._h5_pid, self._image_datasets = None, None, {}
