"""LeRobotDataset v3.0 export and import (dipcom_drake.data.lerobot, `dataset export/import`):
the published layout, and the round trip back to our HDF5 format."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pytest.importorskip("av")
import pyarrow.parquet as pq  # noqa: E402

from dipcom_drake import dataset as dataset_cli  # noqa: E402
from dipcom_drake.data.lerobot import export_lerobot, import_lerobot, read_spec  # noqa: E402
from dipcom_drake.data.reader import DatasetReader  # noqa: E402
from dipcom_drake.data.schema import DatasetSpec  # noqa: E402
from dipcom_drake.data.synthetic import make_synthetic_dataset  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SPEC = DatasetSpec(task="peg", arms=("r1", "r2"), cameras=("front", "r1_wrist"),
                   image_shape=(48, 64))
LENGTHS = [20, 13, 17]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A synthetic dataset (episode 1 failed, contact forces recorded) and its export."""
    tmp = tmp_path_factory.mktemp("lerobot")
    h5 = make_synthetic_dataset(tmp / "peg.h5", SPEC, len(LENGTHS), LENGTHS, seed=3,
                                failed=(1,), contact_force=True)
    root = tmp / "peg_lerobot"
    info = export_lerobot(h5, root)
    return h5, root, info


def test_export_writes_the_v3_layout(exported):
    _, root, info = exported
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert files == ["data/chunk-000/file-000.parquet", "meta/dipcom_drake.json",
                     "meta/episodes/chunk-000/file-000.parquet", "meta/info.json",
                     "meta/stats.json", "meta/tasks.parquet",
                     "videos/observation.images.front/chunk-000/file-000.mp4",
                     "videos/observation.images.r1_wrist/chunk-000/file-000.mp4"]
    on_disk = json.loads((root / "meta/info.json").read_text())
    assert on_disk == info
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == \
        (3, sum(LENGTHS), 1)
    assert info["splits"] == {"train": "0:3"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == \
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    features = info["features"]
    assert features["observation.state"] == {"dtype": "float64", "shape": [20],
                                             "names": SPEC.state_names()}
    assert features["action"]["shape"] == [32] and features["observation.wrench"]["shape"] == [12]
    assert features["observation.r1.contact_normal_force"]["shape"] == [1]
    video = features["observation.images.front"]
    assert video["dtype"] == "video" and video["shape"] == [48, 64, 3]
    assert video["info"]["video.codec"] == "h264" and video["info"]["video.fps"] == 30
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert features[key]["shape"] == [1]

    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert set(data.column_names) == {k for k, f in features.items() if f["dtype"] != "video"}
    assert data.schema.field("observation.state").type == pa.list_(pa.float64(), 20)
    assert data.schema.field("timestamp").type == pa.float32()
    assert data.column("index").to_pylist() == list(range(sum(LENGTHS)))
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["length"] for e in episodes] == LENGTHS
    assert [e["dataset_from_index"] for e in episodes] == [0, 20, 33]
    assert episodes[1]["videos/observation.images.front/from_timestamp"] == pytest.approx(20 / 30)
    assert episodes[2]["videos/observation.images.front/to_timestamp"] == pytest.approx(50 / 30)
    assert episodes[1]["dipcom/success"] is False
    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert tasks.column("task_index").to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    assert episodes[0]["tasks"] == tasks.column("__index_level_0__").to_pylist()
    stats = json.loads((root / "meta/stats.json").read_text())
    state = np.concatenate([data.column("observation.state").combine_chunks().flatten()
                            .to_numpy().reshape(-1, 20)])
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), atol=1e-12)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), atol=1e-9)
    assert np.asarray(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    assert stats["action"]["count"] == [sum(LENGTHS)]
    assert {"q01", "q50", "q99"} <= set(stats["action"])
    assert read_spec(root) == SPEC


def test_import_round_trip_arrays_equal_images_within_the_codec(exported, tmp_path):
    h5, root, _ = exported
    back = import_lerobot(root, tmp_path / "back.h5")
    with DatasetReader(h5) as a, DatasetReader(back) as b:
        assert a.spec == b.spec and a.episode_ids == b.episode_ids
        for k in a.episode_ids:
            ea, eb = a.load_episode(k), b.load_episode(k)
            assert set(ea["obs"]) == set(eb["obs"])
            for key, value in ea["obs"].items():
                if key.endswith(".rgb"):
                    error = np.abs(value.astype(int) - eb["obs"][key].astype(int))
                    assert eb["obs"][key].shape == value.shape
                    assert error.mean() < 3.0 and np.percentile(error, 99) <= 16, key
                else:
                    np.testing.assert_array_equal(eb["obs"][key], value, err_msg=key)
            np.testing.assert_array_equal(eb["actions"], ea["actions"])
            # The synthetic data's timestamps are k / 30, the import's k * (1 / 30) (the
            # simulator's): the same to the last bit or one off.
            np.testing.assert_allclose(eb["timestamps"], ea["timestamps"], rtol=0, atol=1e-12)
            assert b.episode_attrs(k) == a.episode_attrs(k)


def test_cli_export_and_import(exported, tmp_path, capsys):
    h5, _, _ = exported
    out = tmp_path / "cli_export"
    assert dataset_cli.main(["export", "--format", "lerobot", str(h5), str(out),
                             "--successful-only"]) == 0
    assert "2 episodes" in capsys.readouterr().out
    assert dataset_cli.main(["import", str(out), str(tmp_path / "cli.h5")]) == 0
    with DatasetReader(tmp_path / "cli.h5") as reader:
        assert reader.n_episodes == 2 and all(reader.episode_attrs(k).success for k in (0, 1))
    with pytest.raises(FileExistsError):
        export_lerobot(h5, out)


def _lerobot_python() -> Path | None:
    venv = Path(os.environ.get("LEROBOT_VENV", REPO / "outputs" / "lerobot-venv"))
    python = venv / "bin" / "python"
    return python if python.is_file() else None


@pytest.mark.slow
def test_lerobot_reads_every_frame_of_an_export(exported, tmp_path):
    """LeRobot 0.4.4's LeRobotDataset loads the export and each frame equals the HDF5's (where
    benchmarks/interop/run_lerobot_check.sh made its environment; LEROBOT_VENV says where)."""
    python = _lerobot_python()
    if python is None:
        pytest.skip("no lerobot environment (benchmarks/interop/run_lerobot_check.sh makes one)")
    h5, root, _ = exported
    results = tmp_path / "results.json"
    run = subprocess.run([str(python), str(REPO / "benchmarks/interop/check_lerobot.py"),
                          str(h5), str(root), "--out", str(results)],
                         env=dict(os.environ, HF_HUB_OFFLINE="1"), capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    result = json.loads(results.read_text())
    assert result["ok"] and result["frames_checked"] == sum(LENGTHS)
    assert result["versions"]["lerobot"] == "0.4.4"
