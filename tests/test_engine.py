"""The episode engines (dipcom_drake.engine): local and Ray give the same rollouts and episodes.

The Ray tests start a one-node cluster on the loopback address (ray start --head
--node-ip-address 127.0.0.1, 2 CPUs, token authentication with a throwaway token) once for the
module, run short peg rollouts through --ray-address, and stop the cluster at the end. They are
skipped when Ray (the [ray] extra) is not installed.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest

from dipcom_drake import collect, evaluate
from dipcom_drake.data import DatasetReader
from dipcom_drake.engine import EngineError, EngineOptions, in_job_order, run_jobs

from test_evaluate import CAMERA, tiny_checkpoint  # noqa: F401  (the module's fixture)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HAVE_RAY = importlib.util.find_spec("ray") is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="Ray not installed (pip install -e '.[ray]')")


# Without Ray --------------------------------------------------------------------------------------

def test_results_are_put_back_in_job_order():
    finished = [(2, "c"), (0, "a"), (3, "d"), (1, "b"), (5, "f"), (4, "e")]
    assert list(in_job_order(finished)) == [(0, "a"), (1, "b"), (2, "c"), (3, "d"), (4, "e"),
                                            (5, "f")]
    assert list(in_job_order([(1, "b")])) == []  # 0 never came: nothing can be written


def _fails_once(marker_dir: str, job: int) -> int:
    """Raises the first time it sees job 1 (a marker file remembers), else returns 10 * job."""
    marker = os.path.join(marker_dir, f"failed_{job}")
    if job == 1 and not os.path.exists(marker):
        open(marker, "w").close()
        raise RuntimeError("first attempt breaks")
    return 10 * job


def test_local_engine_reports_a_failed_job_and_runs_it_again(tmp_path):
    said = []
    results = run_jobs(functools.partial(_fails_once, str(tmp_path)), [0, 1, 2], EngineOptions(),
                       describe=lambda job: f"job seed {job}", say=said.append)
    assert sorted(results) == [(0, 0), (1, 10), (2, 20)]
    assert len(said) == 1 and said[0].startswith("job seed 1 failed (RuntimeError: first "
                                                 "attempt breaks)")
    fresh = tmp_path / "again"
    fresh.mkdir()
    with pytest.raises(EngineError, match="job seed 1 failed on attempt 1 of 1: RuntimeError"):
        list(run_jobs(functools.partial(_fails_once, str(fresh)), [1], EngineOptions(retries=0),
                      describe=lambda job: f"job seed {job}", say=said.append))


def _dies_or_fails_once(marker_dir: str, job: int) -> int:
    """The first attempt of job 1 kills its own process, that of job 2 raises."""
    marker = os.path.join(marker_dir, f"attempted_{job}")
    first = not os.path.exists(marker)
    open(marker, "w").close()
    if first and job == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    if first and job == 2:
        raise RuntimeError("first attempt breaks")
    return 10 * job


def test_local_workers_replace_a_killed_worker_and_run_its_job_again(tmp_path):
    said = []
    results = run_jobs(functools.partial(_dies_or_fails_once, str(tmp_path)), [0, 1, 2, 3],
                       EngineOptions(workers=2), describe=lambda job: f"job seed {job}",
                       say=said.append)
    assert sorted(results) == [(0, 0), (1, 10), (2, 20), (3, 30)]
    assert sorted(said) == [
        "job seed 1 failed (its worker process died (exit code -9)); running it again "
        "(1 of 1 retries)",
        "job seed 2 failed (RuntimeError: first attempt breaks); running it again "
        "(1 of 1 retries)"]


def test_engine_flags_are_checked_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "eval"
    assert evaluate.main(["--task", "peg", "--policies", "scripted", "--ray-address",
                          "127.0.0.1:1", "--out", str(out), "--no-progress"]) == 2
    assert "--ray-address 127.0.0.1:1: needs --engine ray" in capsys.readouterr().err
    if HAVE_RAY:  # an address where no head listens fails at once, not after minutes
        start = time.perf_counter()
        assert evaluate.main(["--task", "peg", "--policies", "scripted", "--engine", "ray",
                              "--ray-address", f"127.0.0.1:{_free_port()}", "--out", str(out),
                              "--no-progress"]) == 2
        assert "no Ray head answers there" in capsys.readouterr().err
        assert time.perf_counter() - start < 30
    with pytest.raises(SystemExit) as e:
        collect.parse_args(["--task", "peg", "--out", str(tmp_path / "x.h5"), "--engine", "dask"])
    assert e.value.code == 2
    assert not out.exists()


def test_ray_engine_without_ray_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    code = collect.main(["--task", "peg", "--episodes", "1", "--engine", "ray",
                         "--out", str(tmp_path / "peg.h5")])
    assert code == 2 and 'pip install -e ".[ray]"' in capsys.readouterr().err
    assert not (tmp_path / "peg.h5").exists()


# A local Ray cluster --------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_cluster():
    """The address of a Ray head on 127.0.0.1 (2 CPUs), stopped after the module's tests.
    Its workers import this checkout (PYTHONPATH) and use one thread each."""
    if not HAVE_RAY:
        pytest.skip("Ray not installed (pip install -e '.[ray]')")
    port = _free_port()
    temp_dir = tempfile.mkdtemp(prefix="ray_", dir="/tmp")  # short: Ray's socket paths
    env = dict(os.environ,
               RAY_AUTH_TOKEN=secrets.token_hex(32),  # Ray's default token auth, throwaway token
               RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",  # keep 127.0.0.1 (see dipcom_drake.engine)
               PYTHONPATH=os.pathsep.join([REPO] + [p for p in os.environ.get(
                   "PYTHONPATH", "").split(os.pathsep) if p]),
               OMP_NUM_THREADS="1")
    ray_cli = shutil.which("ray", path=os.path.dirname(sys.executable)) or "ray"
    head = subprocess.Popen(
        [ray_cli, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
         "--num-cpus", "2", "--object-store-memory", str(200 * 2 ** 20),
         "--include-dashboard", "false", "--disable-usage-stats", "--temp-dir", temp_dir],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    # `ray start` exits after starting its daemons in its own session, which teardown ends.
    session = head.pid
    try:
        output, _ = head.communicate(timeout=120)
        assert head.returncode == 0, output
        with pytest.MonkeyPatch.context() as mp:
            for name in ("RAY_AUTH_TOKEN", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"):
                mp.setenv(name, env[name])
            mp.delenv("RAY_ADDRESS", raising=False)
            import ray.cloudpickle

            # The test's own functions (a job that dies once) travel to the workers by value.
            ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
            yield f"127.0.0.1:{port}"
    finally:
        _stop_session(session)
        shutil.rmtree(temp_dir, ignore_errors=True)


def _session_processes(session: int) -> list[int]:
    """Processes of the session `ray start` opened (its daemons, their process groups and the
    Ray workers)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == session and fields[0] != "Z":  # field 6 of stat: the session id
            pids.append(int(entry))
    return pids


def _stop_session(session: int) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in _session_processes(session):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 10
        while _session_processes(session) and time.monotonic() < deadline:
            time.sleep(0.2)
        if not _session_processes(session):
            return


def _dies_once(marker_dir: str, real_run, index: int, job):
    """run_job, but the first attempt of episode `index` kills its own worker process."""
    marker = os.path.join(marker_dir, f"died_{job.index}")
    if job.index == index and not os.path.exists(marker):
        open(marker, "w").close()
        os.kill(os.getpid(), signal.SIGKILL)
    return real_run(job)


def _where_imported(_job) -> str:
    import dipcom_drake

    return dipcom_drake.__file__


@needs_ray
def test_ray_workers_run_this_checkout_and_a_failing_job_names_its_seed(ray_cluster, tmp_path):
    options = EngineOptions(engine="ray", ray_address=ray_cluster, retries=0)
    [(_, path)] = list(run_jobs(_where_imported, [0], options))
    assert path.startswith(REPO), path
    said = []
    with pytest.raises(EngineError, match=r"job seed 1 failed on attempt 1 of 1: .*first attempt breaks"):
        list(run_jobs(functools.partial(_fails_once, str(tmp_path)), [1], options,
                      describe=lambda job: f"job seed {job}", say=said.append))


@needs_ray
def test_collect_on_ray_writes_the_episodes_of_the_local_engine(ray_cluster, tmp_path,
                                                                 monkeypatch, capsys):
    """2 episodes of 1 s with 32 x 32 images. On Ray, episode 0's first worker is killed: it is
    reported with its seed and run again, so episode 1 finishes first and waits; the file is
    the one the local engine writes."""
    base = ["--task", "peg", "--duration", "1", "--image-size", "32", "32", "--episodes", "2"]
    local, on_ray = str(tmp_path / "local.h5"), str(tmp_path / "ray.h5")
    assert collect.main(base + ["--out", local]) == 0
    monkeypatch.setattr(collect, "run_job", functools.partial(_dies_once, str(tmp_path),
                                                              collect.run_job, 0))
    capsys.readouterr()
    assert collect.main(base + ["--out", on_ray, "--engine", "ray",
                                "--ray-address", ray_cluster]) == 0
    assert os.path.exists(tmp_path / "died_0")
    err = capsys.readouterr().err
    assert "episode 0 (seed 0, style 0) failed" in err and "running it again" in err
    with DatasetReader(local) as a, DatasetReader(on_ray) as b:
        assert a.episode_ids == b.episode_ids == [0, 1]
        for k in (0, 1):
            assert a.episode_attrs(k) == b.episode_attrs(k)
            ea, eb = a.load_episode(k), b.load_episode(k)
            assert set(ea["obs"]) == set(eb["obs"]) and "front.rgb" in ea["obs"]
            for key in ea["obs"]:
                np.testing.assert_array_equal(ea["obs"][key], eb["obs"][key], err_msg=key)
            np.testing.assert_array_equal(ea["actions"], eb["actions"])
            np.testing.assert_array_equal(ea["timestamps"], eb["timestamps"])


ROLLOUT_KEYS = ("policy", "rollout", "seed", "style", "metrics", "force", "controller_events",
                "sim_time_s")  # everything of a rollout but its timing and file paths


@needs_ray
def test_evaluate_on_ray_gives_the_rollouts_of_the_local_engine(ray_cluster, tiny_checkpoint,
                                                                 tmp_path):
    base = ["--task", "peg", "--policies", str(tiny_checkpoint), "--rollouts", "2",
            "--duration", "1", "--video-camera", CAMERA, "--no-progress"]
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert evaluate.main(base + ["--out", str(local)]) == 0
    assert evaluate.main(base + ["--out", str(on_ray), "--engine", "ray",
                                 "--ray-address", ray_cluster]) == 0
    a = json.loads((local / "results.json").read_text())
    b = json.loads((on_ray / "results.json").read_text())
    assert (a["engine"], b["engine"], b["ray_address"]) == ("local", "ray", ray_cluster)
    ra, rb = a["policies"]["peg_tiny"]["rollouts"], b["policies"]["peg_tiny"]["rollouts"]
    assert [r["seed"] for r in ra] == [r["seed"] for r in rb] == [2000, 2001]  # selection
    assert all(r["policy_latency_s"] for r in rb)  # the policy really ran on Ray
    for x, y in zip(ra, rb):
        assert {k: x[k] for k in ROLLOUT_KEYS} == {k: y[k] for k in ROLLOUT_KEYS}
    fa, fb = np.load(local / "forces.npz"), np.load(on_ray / "forces.npz")
    assert sorted(fa.files) == sorted(fb.files) and fa.files
    for key in fa.files:
        np.testing.assert_array_equal(fa[key], fb[key], err_msg=key)
    # The video and the Meshcat recording came back from the Ray worker and were written here.
    for name in ("videos/peg_tiny.mp4", "rollout.html"):
        assert (on_ray / name).stat().st_size > 1000, name
        assert (on_ray / name).stat().st_size == pytest.approx((local / name).stat().st_size,
                                                               rel=0.2), name
