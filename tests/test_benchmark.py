"""The benchmark CLI: every section at --quick size, its JSON and markdown, and flag checks."""

import json

import pytest

from dipcom_drake import benchmark

MACHINE_KEYS = {"cpu_model", "cpu_cores_logical", "cpu_cores_usable", "gpu", "drake", "torch",
                "torch_threads", "load_average_start", "load_average_end", "date_utc"}


def test_quick_run_of_every_section_writes_json_and_markdown(tmp_path):
    out = tmp_path / "bench"
    assert benchmark.main(["all", "--quick", "--out", str(out)]) == 0
    report = json.loads((out / "benchmark.json").read_text())
    assert report["quick"] is True and report["reps"] == 1
    assert MACHINE_KEYS <= set(report["machine"])
    assert report["machine"]["drake"].startswith("1.")
    sections = report["sections"]
    assert list(sections) == list(benchmark.SECTIONS)
    for name, section in sections.items():
        assert "error" not in section, (name, section)
        assert section["rows"], name

    sim = sections["sim"]["rows"]
    assert {(r["task"], r["cameras"] > 0) for r in sim} == {("peg", False), ("peg", True)}
    assert all(r["real_time_factor"]["median"] > 0 for r in sim)
    controller = {r["systems"]: r for r in sections["controller"]["rows"]}
    assert set(controller) == {"impedance controllers", "safety layer",
                               "safety layer + impedance controllers"}
    assert all(r["arms"] == 2 and r["us_per_step"]["median"] > 0 for r in controller.values())
    policy = sections["policy"]["rows"]
    assert [(r["policy"], r["ddim_steps"]) for r in policy] == [
        ("dipcom", 1), ("dipcom", 10), ("compact", None)]
    assert all(0 < r["latency_median_ms"] <= r["latency_p95_ms"] for r in policy)
    assert {(r["policy"], r["preset"]) for r in sections["train"]["rows"]} == {
        ("dipcom", "tiny"), ("compact", "tiny")}
    assert all(r["samples_per_s"]["median"] > 0 for r in sections["train"]["rows"])
    loops = sections["closed-loop"]["rows"]
    assert [r["torch_threads"] for r in loops][-1] == 1
    for loop in loops:
        assert loop["task"] == "peg" and loop["cameras"] == 3
        assert loop["real_time_factor"]["median"] > 0 and loop["chunk_latency_ms"]["chunks"] >= 1
    assert sections["data"]["rows"][0]["windows_per_s"]["median"] > 0

    text = (out / "benchmark.md").read_text()
    assert report["machine"]["cpu_model"] in text
    for heading in ("## Simulation", "## Controller", "## Policy chunk latency",
                    "## Training throughput", "## Closed loop", "## Dataset sampler"):
        assert heading in text
    assert "python -m dipcom_drake.benchmark all --quick" in text


@pytest.mark.parametrize("argv,message", [
    (["everything", "--out", "X"], "unknown section 'everything'"),
    (["sim", "--out", "X", "--reps", "0"], "--reps: must be between 1 and 1000"),
    (["sim", "--out", "X", "--reps", "two"], "--reps: must be a whole number"),
    (["sim", "--out", "X", "--tasks", "peg,pegs"], "unknown task(s) ['pegs']"),
    (["sim", "--out", "X", "--duration", "-1"], "--duration: must be in (0, 600] seconds"),
    (["sim", "--out", "X", "--device", "gpu"], "--device gpu: must be cpu, cuda, cuda:N"),
    (["sim", "--out", "X", "--threads", "-2"], "--threads: must be between 1 and 1000"),
    (["sim"], "the following arguments are required: --out"),
])
def test_bad_flags_are_refused_with_a_clear_message(argv, message, capsys, tmp_path):
    argv = [str(tmp_path / a) if a == "X" else a for a in argv]
    with pytest.raises(SystemExit) as e:
        benchmark.main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_out_must_be_a_folder_or_a_json_file(tmp_path, capsys):
    existing = tmp_path / "notes.txt"
    existing.write_text("x")
    with pytest.raises(SystemExit):
        benchmark.main(["data", "--out", str(existing)])
    assert "exists and is not a folder" in capsys.readouterr().err
    assert benchmark.output_paths(str(tmp_path / "r.json")) == (tmp_path / "r.json",
                                                                tmp_path / "r.md")
    assert benchmark.output_paths(str(tmp_path)) == (tmp_path / "benchmark.json",
                                                     tmp_path / "benchmark.md")


def test_cuda_device_is_refused_without_a_gpu(capsys, tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with pytest.raises(SystemExit):
        benchmark.main(["policy", "--out", str(tmp_path), "--device", "cuda"])
    assert "no CUDA device is available" in capsys.readouterr().err


def test_a_failing_section_is_reported_and_the_others_still_written(tmp_path, monkeypatch):
    def broken(sizes, reps):
        raise RuntimeError("sampler exploded")

    from dipcom_drake.benchmark import __main__ as command_line  # where run() finds it

    monkeypatch.setattr(command_line, "bench_data", broken)
    out = tmp_path / "r.json"
    assert benchmark.main(["data", "controller", "--quick", "--out", str(out)]) == 1
    report = json.loads(out.read_text())
    assert report["sections"]["data"]["error"] == "RuntimeError: sampler exploded"
    assert report["sections"]["controller"]["rows"]
    assert "FAILED: `RuntimeError: sampler exploded`" in (tmp_path / "r.md").read_text()


def test_closed_loop_profile_of_the_shipped_dipcom_names_the_loop_systems():
    """`shipped --profile`: the per-system cost table of the closed loop (policy, ensemble,
    safety layer, both arms' sensors and controllers), each system's time and calls per
    simulated second, and the C++ rest; the shares add up to the wall time."""
    prof = benchmark.profile_shipped("peg", 0.2)
    rows = {r["system"]: r for r in prof["rows"]}
    for name in ("policy", "temporal_ensemble", "safety_layer", "arm_sensors",
                 "r2.impedance_controller"):
        assert rows[name]["ms_per_sim_s"] > 0 and rows[name]["calls_per_sim_s"] > 0, name
    assert sum(r["fraction"] for r in prof["rows"]) == pytest.approx(1.0, abs=1e-6)
    assert prof["real_time_factor"] == pytest.approx(0.2 / prof["wall_s"])
    # The arms' readings are cached until the plant steps (2 ms): per simulated second 500
    # reads of the plant's outputs, 500 readings per arm and one copy per output read (2 arms
    # x pose and wrench), not one computation per 1 kHz reader.
    assert rows["arm_sensors"]["calls_per_sim_s"] <= 1.05 * 500 * (1 + 2 + 4)
    assert benchmark.profile_shipped("no_such_task", 0.1) is None
