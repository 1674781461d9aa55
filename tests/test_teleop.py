"""Teleoperation driven by code: the action system, the session and the Meshcat mapping."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from dipcom_drake.recording import HUMAN_STYLE, with_image_size
from dipcom_drake.data import DatasetReader, count_episodes
from dipcom_drake.scenario_load import load_scenario
from dipcom_drake.teleop import MeshcatTeleop, TeleopActionSystem, TeleopCommand, TeleopSession

PERIOD = 1.0 / 30.0


@pytest.fixture(scope="module")
def scenario():
    return with_image_size(load_scenario("peg"), (32, 32))


def test_action_system_copies_the_command_at_the_action_rate(scenario):
    command = TeleopCommand(scenario)
    system = TeleopActionSystem(command, PERIOD)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    a0 = command.action()
    assert a0.shape == (32,)
    np.testing.assert_array_equal(system.action_output.Eval(context), a0)
    command.position["r1"] = command.position["r1"] + [0.0, 0.0, 0.05]
    command.mode["r2"] = "low"
    # The output is the Context's state, not the object: unchanged until an update runs.
    np.testing.assert_array_equal(system.action_output.Eval(context), a0)
    simulator.AdvanceTo(0.5 * PERIOD)  # the periodic update at t = 0
    a1 = np.array(system.action_output.Eval(context))
    assert a1[2] == pytest.approx(a0[2] + 0.05)
    np.testing.assert_array_equal(a1[16 + 10:32], scenario.arm("r2").stiffness_low.diagonal())
    command.gripper_width["r1"] = 0.03
    simulator.AdvanceTo(0.9 * PERIOD)
    np.testing.assert_array_equal(system.action_output.Eval(context), a1)
    simulator.AdvanceTo(1.1 * PERIOD)
    assert system.action_output.Eval(context)[9] == pytest.approx(0.03)


@pytest.fixture(scope="module")
def session(scenario, tmp_path_factory):
    path = str(tmp_path_factory.mktemp("teleop") / "peg_human.h5")
    with TeleopSession(scenario, out=path, seed=11) as s:
        s.path = path
        yield s


def test_session_moves_toggles_records_saves_and_discards(session):
    s = session
    xyz0, rpy0 = s.start_pose("r1")
    np.testing.assert_allclose(s.measured_pose("r1")[:3], xyz0, atol=1e-3)
    s.start()
    s.set_pose("r1", xyz0 + [0.0, 0.0, 0.03], rpy0)
    s.set_gripper("r2", 0.05)  # clamped commands go straight through
    s.step(0.8)
    assert s.measured_pose("r1")[2] > xyz0[2] + 0.02  # moved toward the slider target
    assert s.toggle_stiffness("r1") == "low"
    s.step(0.2)
    s.stop()
    steps = s.recorded_steps
    assert steps == 31  # the start sample + 30 periods
    s.step(0.2)  # stopped: nothing more is recorded
    assert s.recorded_steps == steps
    assert s.save() == 0
    with DatasetReader(s.path) as reader:
        assert reader.episode_ids == [0]
        attrs = reader.episode_attrs(0)
        assert (attrs.style, attrs.seed) == (HUMAN_STYLE, 11)
        assert "success" in attrs.metrics and attrs.scenario_yaml
        episode = reader.load_episode(0)
        obs = episode["obs"]
        assert obs["front.rgb"].shape == (steps, 32, 32, 3)
        assert obs["r1.pose"].shape == (steps, 9) and obs["r2.wrench"].shape == (steps, 6)
        assert obs["r1.contact_normal_force"].shape == (steps,)
        actions = episode["actions"]
        assert actions.shape == (steps, 32)
        np.testing.assert_allclose(episode["timestamps"], np.arange(steps) * PERIOD, atol=1e-9)
        high = s.scenario.arm("r1").stiffness_high.diagonal()
        low = s.scenario.arm("r1").stiffness_low.diagonal()
        np.testing.assert_array_equal(actions[0, 10:16], high)
        np.testing.assert_array_equal(actions[-1, 10:16], low)
        assert actions[-1, 2] == pytest.approx(xyz0[2] + 0.03)
        assert actions[-1, 16 + 9] == pytest.approx(0.05)
    # Saving reset the scene and the command for the next episode.
    assert s.command.mode["r1"] == "high" and s.time < 2 * PERIOD
    np.testing.assert_allclose(s.measured_pose("r1")[:3], xyz0, atol=1e-3)
    assert s.seed == 12
    # A discarded recording writes nothing.
    s.start()
    s.step(0.2)
    s.discard()
    assert count_episodes(s.path) == 1
    with pytest.raises(RuntimeError):
        s.save()  # nothing recorded
    with pytest.raises(KeyError):
        s.set_pose("r3", xyz0, rpy0)


def _click(meshcat: Meshcat, name: str) -> None:
    """A browser's button click, as the websocket message Meshcat receives (msgpack map)."""
    def text(value: str) -> bytes:
        data = value.encode()
        return bytes([0xA0 + len(data)]) + data
    meshcat._InjectWebsocketMessage(
        bytes([0x82]) + text("type") + text("button") + text("name") + text(name))


def test_meshcat_widgets_drive_the_session(session):
    s = session
    meshcat = Meshcat()
    gui = MeshcatTeleop(meshcat, s)
    xyz0, rpy0 = s.start_pose("r2")
    meshcat.SetSliderValue("r2 z [m]", xyz0[2] + 0.02)
    meshcat.SetSliderValue("r2 yaw [deg]", 10.0)
    _click(meshcat, "r2 stiffness low/high")
    assert gui.poll(say=lambda line: None)
    assert s.command.position["r2"][2] == pytest.approx(xyz0[2] + 0.02)
    assert s.command.mode["r2"] == "low"
    # The start orientation turned 10 degrees about the world z axis.
    from dipcom_drake.kinematics import rpy_deg_transform
    R = rpy_deg_transform(s.command.rpy_deg["r2"], xyz0).rotation()
    R0 = rpy_deg_transform(rpy0, xyz0).rotation()
    angle = np.degrees(np.arccos(np.clip((np.trace((R @ R0.inverse()).matrix()) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(10.0, abs=1e-6)
    before = count_episodes(s.path)
    _click(meshcat, "Start")
    gui.poll(say=lambda line: None)
    assert s.recording
    s.step(0.1)
    _click(meshcat, "Discard")
    gui.poll(say=lambda line: None)
    assert not s.recording and count_episodes(s.path) == before
    assert meshcat.GetSliderValue("r2 z [m]") == pytest.approx(xyz0[2], abs=1e-3)
    _click(meshcat, "Quit")
    assert not gui.poll(say=lambda line: None)
