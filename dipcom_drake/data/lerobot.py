"""Our HDF5 datasets as LeRobotDataset v3.0 folders, and back (numpy, pyarrow and av only).

    export_lerobot("outputs/peg.h5", "outputs/peg_lerobot")     # python -m dipcom_drake.dataset
    import_lerobot("outputs/peg_lerobot", "outputs/peg_back.h5")   #   export / import

The folder follows LeRobot's v3.0 layout (codebase_version "v3.0"; files grouped in chunks of
at most CHUNKS_SIZE files, episodes never split across files)::

    meta/info.json                         fps, features (dtype, shape, names), totals, splits,
                                           data_path / video_path templates, chunks_size, ...
    meta/stats.json                        per feature min, max, mean, std, count, q01..q99
                                           (images: per channel, in [0, 1], shape (3, 1, 1))
    meta/tasks.parquet                     the task's instruction (index) -> task_index
    meta/episodes/chunk-000/file-000.parquet   one row per episode: length, tasks, its rows
                                           in the data files and its span in each video file,
                                           per-episode stats, and our episode attributes
                                           (dipcom/style, seed, success, flags, metrics,
                                           scenario_yaml)
    meta/dipcom_drake.json                 our DatasetSpec (task, arms, cameras, image size,
                                           action rate), so an import needs nothing else
    data/chunk-000/file-000.parquet        one row per frame: observation.state,
                                           observation.wrench, action (float64, our layout),
                                           observation.<arm>.contact_normal_force (where
                                           every episode has it), timestamp (float32),
                                           frame_index, episode_index, index, task_index
    videos/observation.images.<camera>/chunk-000/file-000.mp4   the frames at fps, episodes
                                           one after another (from/to_timestamp in the
                                           episodes metadata)

The low-dimensional arrays are stored as float64 (the HDF5 dtype), so they round-trip
exactly; frames go through the video codec (H.264 at full colour resolution, yuv444p: LeRobot's
decoders read it, and it keeps the small images' colour edges that yuv420p blurs, any image
size), so they come back within its error. Timestamps are stored as float32, as the format has them; an import restores
``frame_index / fps`` in the simulator's arithmetic (``k * (1 / fps)``, exact for datasets
that ``collect`` wrote).
"""

from __future__ import annotations

import json
import os
import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np

from dipcom_drake.data.reader import ACTION_KEY, STATE_KEY, WRENCH_KEY, DatasetReader
from dipcom_drake.data.schema import (
    FORMAT_NAME, FORMAT_VERSION, DatasetError, DatasetSpec, EpisodeAttrs,
)
from dipcom_drake.layout import GRIPPER_SLICE, POSE, STATE_DIM_PER_ARM, WRENCH_DIM, arm_slice

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILES_SIZE_IN_MB = 100  # a data file is closed after the episode that passes this
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
SPEC_PATH = "meta/dipcom_drake.json"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
IMAGE_PREFIX = "observation.images."
# Episode attributes of ours in the episodes metadata: column -> EpisodeAttrs field.
ATTR_COLUMNS = {f"dipcom/{name}": name for name in
                ("style", "seed", "success", "flags", "metrics", "scenario_yaml")}
# The instruction of each task (LeRobot's "task"), by our task name.
TASK_INSTRUCTIONS = {
    "grinding": "grind the coarse powder in the mortar with the pestle",
    "eraser": "erase the pencil marks on the notepad with the eraser",
    "peg": "insert the round peg into the hole of the part held by the other arm",
    "peg_cuboid": "insert the square peg into the hole of the part held by the other arm",
}
# Video encoding: codec, pixel format and the encoder options (quality, a keyframe every 2
# frames as LeRobot's encoder sets it for random access, no B-frames).
VIDEO_CODEC = "libx264"
VIDEO_PIX_FMT = "yuv444p"
VIDEO_OPTIONS = {"crf": "10", "g": "2", "bf": "0", "preset": "medium"}
# The per-frame index columns every LeRobot dataset has.
_INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _location(i: int) -> dict:
    chunk, file = divmod(int(i), CHUNKS_SIZE)
    return {"chunk_index": chunk, "file_index": file}


def contact_force_key(arm: str) -> str:
    return f"observation.{arm}.contact_normal_force"


def lerobot_features(spec: DatasetSpec, contact_arms=(), video_info: dict | None = None) -> dict:
    """info.json's "features" of a dataset of `spec` (see the module docstring)."""
    h, w = spec.image_shape
    features = {}
    for camera in spec.cameras:
        features[IMAGE_PREFIX + camera] = {
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": dict(video_info or {})}
    features[STATE_KEY] = {"dtype": "float64", "shape": [spec.state_dim],
                           "names": spec.state_names()}
    features[WRENCH_KEY] = {"dtype": "float64", "shape": [spec.wrench_dim],
                            "names": spec.wrench_names()}
    for arm in contact_arms:
        features[contact_force_key(arm)] = {"dtype": "float64", "shape": [1],
                                            "names": ["normal_force"]}
    features[ACTION_KEY] = {"dtype": "float64", "shape": [spec.action_dim],
                            "names": spec.action_names()}
    features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for key in _INDEX_COLUMNS[1:]:
        features[key] = {"dtype": "int64", "shape": [1], "names": None}
    return features


def feature_stats(values: np.ndarray, image: bool = False) -> dict:
    """min, max, mean, std, count and the quantiles of (T, ...) values over the first axis
    (images (T, H, W, 3) uint8: per channel in [0, 1], shaped (3, 1, 1))."""
    if image:
        values = values.reshape(-1, 3).astype(np.float64) / 255.0
    else:
        values = np.asarray(values, np.float64).reshape(len(values), -1)
    stats = {"min": values.min(0), "max": values.max(0), "mean": values.mean(0),
             "std": values.std(0), "count": np.array([len(values)])}
    for q, value in zip(QUANTILES, np.quantile(values, QUANTILES, axis=0)):
        stats[f"q{int(round(q * 100)):02d}"] = value
    if image:
        stats = {k: (v if k == "count" else v.reshape(3, 1, 1)) for k, v in stats.items()}
    return {k: np.asarray(v).tolist() for k, v in stats.items()}


def merge_stats(parts: list[dict], counts: list[int]) -> dict:
    """Dataset stats from per-episode stats: exact min, max, mean and std; quantiles as the
    count-weighted mean of the episodes' (as LeRobot aggregates them)."""
    w = np.asarray(counts, float) / np.sum(counts)
    out = {}
    for key in parts[0]:
        arrays = [np.asarray(p[key], float) for p in parts]
        if key == "min":
            out[key] = np.min(arrays, axis=0)
        elif key == "max":
            out[key] = np.max(arrays, axis=0)
        elif key == "count":
            out[key] = np.array([int(np.sum(counts))])
        elif key == "std":
            means = np.stack([np.asarray(p["mean"], float) for p in parts])
            mean = np.tensordot(w, means, axes=1)
            second = np.tensordot(w, np.stack(arrays) ** 2 + means ** 2, axes=1)
            out[key] = np.sqrt(np.maximum(second - mean ** 2, 0.0))
        else:  # mean and quantiles
            out[key] = np.tensordot(w, np.stack(arrays), axes=1)
    return {k: np.asarray(v).tolist() for k, v in out.items()}


class _VideoFile:
    """One mp4 of a camera: frames appended at `fps`, pts counting frames from 0."""

    def __init__(self, path: Path, fps: float, shape: tuple[int, int]):
        import av

        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), "w")
        rate = Fraction(fps).limit_denominator(1000)
        self._stream = self._container.add_stream(VIDEO_CODEC, rate=rate,
                                                  options=dict(VIDEO_OPTIONS))
        self._stream.height, self._stream.width = shape
        self._stream.pix_fmt = VIDEO_PIX_FMT
        self.frames = 0

    def write(self, frames: np.ndarray) -> None:
        import av

        for rgb in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = self.frames
            self.frames += 1
            for packet in self._stream.encode(frame):
                self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def video_info(path: Path) -> dict:
    """info.json's "info" of a feature's video, read from its first file."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {"video.height": stream.height, "video.width": stream.width,
                "video.codec": stream.codec_context.codec.canonical_name,
                "video.pix_fmt": stream.pix_fmt, "video.is_depth_map": False,
                "video.fps": int(round(float(stream.base_rate))), "video.channels": 3,
                "has_audio": False}


def _fixed_list(values: np.ndarray):
    import pyarrow as pa

    values = np.ascontiguousarray(values, np.float64)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), values.shape[1])


def _write_tasks(root: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as pandas writes a frame {task_index} indexed by the task strings."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                     "numpy_type": "int64", "metadata": None},
                    {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                     "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}}
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      "__index_level_0__": pa.array(tasks, pa.string())})
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, root / TASKS_PATH)


def _prepare_out(root: Path, overwrite: bool) -> None:
    if root.exists() and any(root.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{root} exists and is not empty (pass overwrite)")
        shutil.rmtree(root)
    (root / "meta").mkdir(parents=True, exist_ok=True)


def export_lerobot(h5_path: str | os.PathLike, out: str | os.PathLike, overwrite: bool = False,
                   include_failed: bool = True, progress=None) -> dict:
    """Writes the HDF5 dataset `h5_path` as a LeRobotDataset v3.0 folder `out`; returns its
    info.json. `include_failed`: also the episodes with success False (flagged)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(out)
    with DatasetReader(h5_path) as reader:
        spec = reader.spec
        ids = reader.select(include_failed=include_failed)
        if not ids:
            raise DatasetError(reader.path, "no episodes to export")
        contact_arms = [arm for arm in spec.arms if all(
            reader.has_key(k, f"obs/{spec.arm_key(arm, 'contact_normal_force')}") for k in ids)]
        _prepare_out(root, overwrite)
        fps = spec.action_rate_hz
        task = TASK_INSTRUCTIONS.get(spec.task, spec.task)
        features = lerobot_features(spec, contact_arms)
        frame_bytes = 8 * (spec.state_dim + spec.wrench_dim + spec.action_dim
                           + len(contact_arms) + len(_INDEX_COLUMNS))
        file_index, file_rows, writer, videos = 0, 0, None, {}
        episodes, episode_stats, total = [], [], 0
        for n, k in enumerate(ids):
            if writer is not None and file_rows * frame_bytes >= DATA_FILES_SIZE_IN_MB * 2 ** 20:
                writer.close()
                for video in videos.values():
                    video.close()
                writer, videos, file_rows = None, {}, 0
                file_index += 1
            low = reader.load_lowdim(k)
            length = len(low["timestamps"])
            columns = {STATE_KEY: _fixed_list(low[STATE_KEY]),
                       WRENCH_KEY: _fixed_list(low[WRENCH_KEY])}
            stats = {STATE_KEY: feature_stats(low[STATE_KEY]),
                     WRENCH_KEY: feature_stats(low[WRENCH_KEY])}
            for arm in contact_arms:
                force = reader.dataset(k, f"obs/{spec.arm_key(arm, 'contact_normal_force')}")[:]
                columns[contact_force_key(arm)] = pa.array(np.asarray(force, np.float64))
                stats[contact_force_key(arm)] = feature_stats(force)
            columns[ACTION_KEY] = _fixed_list(low[ACTION_KEY])
            stats[ACTION_KEY] = feature_stats(low[ACTION_KEY])
            frame_index = np.arange(length, dtype=np.int64)
            index = {"timestamp": (frame_index / fps).astype(np.float32),
                     "frame_index": frame_index, "episode_index": np.full(length, n, np.int64),
                     "index": total + frame_index, "task_index": np.zeros(length, np.int64)}
            for key, values in index.items():
                columns[key] = pa.array(values)
                stats[key] = feature_stats(values)
            table = pa.table(columns)
            if writer is None:
                path = root / DATA_PATH.format(**_location(file_index))
                path.parent.mkdir(parents=True, exist_ok=True)
                writer = pq.ParquetWriter(path, table.schema, compression="snappy")
            writer.write_table(table)
            row = {"episode_index": n, "tasks": [task], "length": length,
                   "data/chunk_index": _location(file_index)["chunk_index"],
                   "data/file_index": _location(file_index)["file_index"],
                   "dataset_from_index": total, "dataset_to_index": total + length}
            for camera in spec.cameras:
                key = IMAGE_PREFIX + camera
                if key not in videos:
                    videos[key] = _VideoFile(
                        root / VIDEO_PATH.format(video_key=key, **_location(file_index)), fps,
                        spec.image_shape)
                frames = reader.frames(k, camera)
                start = videos[key].frames
                videos[key].write(frames)
                stats[key] = feature_stats(frames, image=True)
                row.update({f"videos/{key}/chunk_index": _location(file_index)["chunk_index"],
                            f"videos/{key}/file_index": _location(file_index)["file_index"],
                            f"videos/{key}/from_timestamp": start / fps,
                            f"videos/{key}/to_timestamp": (start + length) / fps})
            attrs = reader.episode_attrs(k)
            row.update({"dipcom/style": attrs.style, "dipcom/seed": attrs.seed,
                        "dipcom/success": attrs.success, "dipcom/flags": json.dumps(attrs.flags),
                        "dipcom/metrics": json.dumps(attrs.metrics),
                        "dipcom/scenario_yaml": attrs.scenario_yaml,
                        "dipcom/source_episode": int(k),
                        "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            for key, values in stats.items():
                for name, value in values.items():
                    row[f"stats/{key}/{name}"] = np.asarray(value, float).ravel().tolist() \
                        if name != "count" else [int(value[0])]
            episodes.append(row)
            episode_stats.append(stats)
            total += length
            file_rows += length
            if progress is not None:
                progress(n + 1, len(ids))
        writer.close()
        for video in videos.values():
            video.close()
    pq.write_table(pa.Table.from_pylist(episodes),
                   _mkdir(root / EPISODES_PATH.format(**_location(0))))
    _write_tasks(root, [task])
    lengths = [e["length"] for e in episodes]
    stats = {key: merge_stats([s[key] for s in episode_stats], lengths)
             for key in episode_stats[0]}
    _write_json(root / STATS_PATH, stats)
    if spec.cameras:
        info_of_video = video_info(root / VIDEO_PATH.format(
            video_key=IMAGE_PREFIX + spec.cameras[0], **_location(0)))
        features = lerobot_features(spec, contact_arms, info_of_video)
    info = {"codebase_version": CODEBASE_VERSION,
            "robot_type": "ur5e" if spec.n_arms == 1 else f"ur5e_x{spec.n_arms}",
            "total_episodes": len(episodes), "total_frames": total, "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": int(fps) if float(fps).is_integer() else fps,
            "splits": {"train": f"0:{len(episodes)}"}, "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if spec.cameras else None, "features": features}
    _write_json(root / INFO_PATH, info)
    _write_json(root / SPEC_PATH, {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                                   "task": spec.task, "arms": list(spec.arms),
                                   "cameras": list(spec.cameras),
                                   "image_shape": list(spec.image_shape),
                                   "action_rate_hz": spec.action_rate_hz,
                                   "source": os.path.basename(os.fspath(h5_path))})
    return info


def _mkdir(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4) + "\n")


# Import -----------------------------------------------------------------------------------------

def read_spec(root: str | os.PathLike) -> DatasetSpec:
    """The DatasetSpec of a folder that export_lerobot wrote (its meta/dipcom_drake.json)."""
    path = Path(root) / SPEC_PATH
    if not path.is_file():
        raise DatasetError(os.fspath(root), f"no {SPEC_PATH}: not exported by dipcom_drake; pass "
                                            f"the DatasetSpec of its arms and cameras (see "
                                            f"docs/lerobot.md)")
    meta = json.loads(path.read_text())
    return DatasetSpec(task=meta["task"], arms=tuple(meta["arms"]),
                       cameras=tuple(meta["cameras"]), image_shape=tuple(meta["image_shape"]),
                       action_rate_hz=float(meta["action_rate_hz"]))


def decode_video(path: Path) -> np.ndarray:
    """Every frame of an mp4 as (n, H, W, 3) uint8, in presentation order."""
    import av

    with av.open(str(path)) as container:
        frames = [(frame.pts, frame.to_ndarray(format="rgb24"))
                  for frame in container.decode(video=0)]
    frames.sort(key=lambda item: item[0])
    return np.stack([f for _, f in frames])


def import_lerobot(root: str | os.PathLike, h5_path: str | os.PathLike,
                   spec: DatasetSpec | None = None, overwrite: bool = False,
                   progress=None) -> str:
    """Reads a LeRobotDataset v3.0 folder into our HDF5 format; returns the file's path.

    `spec`: the dataset's task, arms, cameras, image size and rate (None: from the folder's
    meta/dipcom_drake.json). The folder's observation.state, observation.wrench and action
    must be laid out as ours (:mod:`dipcom_drake.layout`, per arm), its cameras stored as
    ``observation.images.<camera>``."""
    import pyarrow.parquet as pq

    from dipcom_drake.data.writer import DatasetWriter

    root = Path(root)
    spec = read_spec(root) if spec is None else spec
    info = json.loads((root / INFO_PATH).read_text())
    if not str(info.get("codebase_version", "")).startswith("v3"):
        raise DatasetError(os.fspath(root), f"codebase_version {info.get('codebase_version')!r}"
                                            f": this reads LeRobot v3.0 folders")
    features = info["features"]
    for key, size in ((STATE_KEY, spec.state_dim), (WRENCH_KEY, spec.wrench_dim),
                      (ACTION_KEY, spec.action_dim)):
        if key not in features or list(features[key]["shape"]) != [size]:
            raise DatasetError(os.fspath(root), f"feature {key!r} of shape "
                                                f"{features.get(key, {}).get('shape')}; the "
                                                f"spec's layout needs [{size}]")
    fps = float(info["fps"])
    episodes = pq.read_table(sorted((root / "meta/episodes").glob("*/*.parquet"))).to_pylist()
    episodes.sort(key=lambda e: e["episode_index"])
    if os.path.exists(h5_path) and not overwrite:
        raise FileExistsError(f"{h5_path} exists (pass overwrite)")
    data_tables, video_frames = {}, {}
    with DatasetWriter(h5_path, spec, mode="w") as writer:
        for n, ep in enumerate(episodes):
            where = (ep["data/chunk_index"], ep["data/file_index"])
            if where not in data_tables:
                data_tables = {where: pq.read_table(root / info["data_path"].format(
                    chunk_index=where[0], file_index=where[1])).to_pydict()}
            table = data_tables[where]
            rows = np.flatnonzero(np.asarray(table["episode_index"]) == ep["episode_index"])
            rows = rows[np.argsort(np.asarray(table["frame_index"])[rows])]
            column = lambda key: np.asarray([table[key][i] for i in rows], np.float64)  # noqa: E731
            state, wrench, action = column(STATE_KEY), column(WRENCH_KEY), column(ACTION_KEY)
            obs = {}
            for camera in spec.cameras:
                key = IMAGE_PREFIX + camera
                location = (ep[f"videos/{key}/chunk_index"], ep[f"videos/{key}/file_index"])
                if (key, location) not in video_frames:
                    video_frames = {k: v for k, v in video_frames.items() if k[0] != key}
                    video_frames[(key, location)] = decode_video(root / info["video_path"].format(
                        video_key=key, chunk_index=location[0], file_index=location[1]))
                start = int(round(ep[f"videos/{key}/from_timestamp"] * fps))
                obs[spec.image_key(camera)] = video_frames[(key, location)][start:start + len(rows)]
            for i, arm in enumerate(spec.arms):
                block = state[:, arm_slice(i, STATE_DIM_PER_ARM)]
                obs[spec.arm_key(arm, "pose")] = block[:, POSE]
                obs[spec.arm_key(arm, "gripper_width")] = block[:, GRIPPER_SLICE]
                obs[spec.arm_key(arm, "wrench")] = wrench[:, arm_slice(i, WRENCH_DIM)]
                if contact_force_key(arm) in table:
                    obs[spec.arm_key(arm, "contact_normal_force")] = column(contact_force_key(arm))
            frame_index = np.asarray([table["frame_index"][i] for i in rows], np.float64)
            episode = {"obs": obs, "actions": action, "timestamps": frame_index * (1.0 / fps)}
            writer.write_episode(episode, _episode_attrs(ep))
            if progress is not None:
                progress(n + 1, len(episodes))
    return os.fspath(h5_path)


def _episode_attrs(ep: dict) -> EpisodeAttrs:
    """Our attributes of an episode row (defaults where another tool wrote the folder)."""
    if "dipcom/style" not in ep:
        return EpisodeAttrs(style=0, seed=int(ep["episode_index"]), success=True)
    return EpisodeAttrs(style=int(ep["dipcom/style"]), seed=int(ep["dipcom/seed"]),
                        success=bool(ep["dipcom/success"]),
                        flags=tuple(json.loads(ep["dipcom/flags"])),
                        metrics=json.loads(ep["dipcom/metrics"]),
                        scenario_yaml=ep["dipcom/scenario_yaml"])
