"""A recording's camera frames rendered in a second process while the simulation runs.

A scripted demonstrator reads no images: its episode records them for the dataset only. Inline,
the cameras render in the simulation's own thread (about 3 ms a 96 x 96 frame on this
project's 2-core machine, a third of the scripted peg task's wall time with its three cameras
at 30 Hz). A :class:`FrameRenderer` moves that work to a worker process with a copy of the
cell's station and task systems (:func:`dipcom_drake.cell.build_camera_rig`), so it runs on a
second core beside the plant's step. The recording cell is built without cameras; at each
frame time the recorder sends the plant's positions (the body poses, hence every perception
geometry's pose, are a function of them) and, whenever a task system redraws its visuals
(pencil marks, powder tiles), that system's state, in the order the simulation did it. The
worker replays the redraws, renders every camera and sends the images back; ``frames()``
gathers them at the end of the episode.

```
 simulation process                          worker process (spawned)
 record(t_k): plant positions q(t_k)  ──────►  set q, render every camera  ──► images(t_k)
 UpdateVisuals(ctx): the system's state ────►  set that state, UpdateVisuals
 frames()  ◄────────────────────────────────────────────────────────────────── all images
```

The worker's rig registers the same geometry in the same order and renders the same way, so the
images are the inline ones, bit for bit over whole episodes of the peg tasks and grinding
(``tests/test_frame_renderer.py``, ``benchmarks/realtime/2026-12-17_frame-worker/``). The eraser's differ in a few
pixels where coplanar mark boxes meet: there the draw order decides, and it differs between
two inline cells built in one process as well. The CPU time per episode is about the same as
inline (plus the worker's start, about 1 s, and the transfers); what changes is that one
episode uses two cores. Where the cores are already busy (``collect --workers 2`` on 2 cores)
there is nothing to gain and episodes render inline (``rollout.frame_render_mode``,
``engine.frame_render_mode_for``). Messages are pickles between two processes of one
checkout, never stored.

Only frames at the action steps are supported: every camera's fps must equal the action rate
(as in every shipped scenario); otherwise rollouts render inline.
"""

from __future__ import annotations

import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
import traceback
import weakref
from pathlib import Path

import numpy as np


# How often a blocked wait for the worker wakes up [s] (a dead worker is seen at once: its output
# closes).
_POLL_S = 1.0
_HEADER = struct.Struct("<Q")


def _write(stream, message) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_HEADER.pack(len(data)))
    stream.write(data)
    stream.flush()


def _read(stream):
    """The next message of `stream`, or None at its end."""
    header = stream.read(_HEADER.size)
    if len(header) < _HEADER.size:
        return None
    (size,) = _HEADER.unpack(header)
    data = stream.read(size)
    if len(data) < size:
        return None
    return pickle.loads(data)


def _pump(read, put) -> None:
    """Puts every message `read()` gives until it gives None (the stream's end), then None."""
    while True:
        message = read()
        put(message)
        if message is None:
            return


def _send_all(outbox: queue.SimpleQueue, stream) -> None:
    """Writes every message of `outbox` to `stream` until a None, then closes it."""
    try:
        while (message := outbox.get()) is not None:
            _write(stream, message)
        stream.close()
    except (BrokenPipeError, ValueError):  # (the worker ended: frames() reports it)
        pass


def _serve(requests: queue.SimpleQueue, results) -> None:
    """The worker's loop: builds the camera rig of the first request's scenario, then answers
    the requests in order, writing each result with `results(message)`."""
    from dipcom_drake.cell import build_camera_rig

    scenario = requests.get()
    rig = build_camera_rig(scenario)
    plant = rig.info.plant
    ports = [rig.station.GetOutputPort(f"{name}.rgb_image") for name in scenario.camera_names]

    def fresh_context():
        """A new context (the visuals as built, as in an episode's new cell context) and the
        plant's and station's in it."""
        context = rig.diagram.CreateDefaultContext()
        return (context, plant.GetMyContextFromRoot(context),
                rig.station.GetMyContextFromRoot(context))

    context, plant_context, station_context = fresh_context()
    # The first render sets up the renderer (about 1 s): before "ready".
    for port in ports:
        port.Eval(station_context)
    results(("ready",))
    while True:
        message = requests.get()
        if message is None or message[0] == "stop":
            return
        kind = message[0]
        if kind == "begin":
            context, plant_context, station_context = fresh_context()
        elif kind == "visuals":
            _, name, groups = message
            system = rig.systems[name]
            system_context = system.GetMyMutableContextFromRoot(context)
            for index, value in enumerate(groups):
                system_context.SetDiscreteState(index, value)
            system.UpdateVisuals(context)
        elif kind == "frame":
            plant.SetPositions(plant_context, message[1])
            results(("frame", [np.array(port.Eval(station_context).data[:, :, :3],
                                        dtype=np.uint8) for port in ports]))
        else:
            raise ValueError(f"frame renderer: unknown request {kind!r}")


def main() -> None:
    """The worker process (``python -m dipcom_drake.frame_renderer``): requests on stdin,
    results on the stdout it was started with (anything else printed goes to stderr)."""
    # Ctrl-C reaches the whole process group: the simulation process handles it, and this
    # worker ends when its input closes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    channel = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    requests = queue.SimpleQueue()
    # (A thread drains stdin while the loop renders, so the simulation never waits on a full
    # pipe.)
    threading.Thread(target=_pump, args=(lambda: _read(sys.stdin.buffer), requests.put),
                     daemon=True).start()
    try:
        _serve(requests, lambda message: _write(channel, message))
    except BaseException:  # noqa: BLE001 - reported to the simulation process
        try:
            _write(channel, ("error", traceback.format_exc()))
        except OSError:
            pass
        raise SystemExit(1)


def _stop(process, outbox) -> None:
    outbox.put(("stop",))
    outbox.put(None)
    try:
        process.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=5.0)


class FrameRenderer:
    """Renders the camera frames of a recording of `cell` in a worker process.

    `cell` is the recording cell (built without cameras); `cell.scenario` names the cameras.
    Per episode: ``begin(context)`` (sends the frame of the episode's start), ``frame(context)``
    at each later frame time, ``frames()`` for all of them. Every task system of the cell with
    an ``UpdateVisuals`` method has it wrapped so that each redraw is replayed in the worker;
    ``close()`` (or garbage collection) stops the worker and unwraps them."""

    def __init__(self, cell):
        self.camera_names = list(cell.scenario.camera_names)
        if not self.camera_names:
            raise ValueError(f"FrameRenderer: scenario {cell.scenario.task!r} has no cameras")
        self._plant = cell.info.plant
        # The worker imports this checkout's package, whatever the caller's sys.path.
        package_root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [package_root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        self._process = subprocess.Popen([sys.executable, "-m", "dipcom_drake.frame_renderer"],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self._outbox = queue.SimpleQueue()
        self._inbox = queue.SimpleQueue()
        # Two threads move the bytes (each waits in a system call, without the GIL), so neither
        # side ever blocks the other on a full pipe.
        stdin, stdout = self._process.stdin, self._process.stdout
        threading.Thread(target=_send_all, args=(self._outbox, stdin), daemon=True).start()
        threading.Thread(target=_pump, args=(lambda: _read(stdout), self._inbox.put),
                         daemon=True).start()
        self._outbox.put(cell.scenario)
        self._finalizer = weakref.finalize(self, _stop, self._process, self._outbox)
        self._ready = False
        self._ended = None  # why the worker stopped answering, once it has
        self._sent = 0
        self._frames = []
        self._wrapped = {}
        for name, system in cell.systems.items():
            if hasattr(system, "UpdateVisuals"):
                self._wrap_visuals(name, system)

    def _wrap_visuals(self, name: str, system) -> None:
        original = system.UpdateVisuals
        renderer = self

        def UpdateVisuals(root_context):
            changed = original(root_context)
            system_context = system.GetMyContextFromRoot(root_context)
            groups = [np.array(system_context.get_discrete_state(i).get_value())
                      for i in range(system_context.num_discrete_state_groups())]
            renderer._outbox.put(("visuals", name, groups))
            return changed

        system.UpdateVisuals = UpdateVisuals
        self._wrapped[name] = system

    def _take(self, block: bool) -> bool:
        """Takes one result from the worker (waiting for it when `block`); False if none."""
        if self._ended is not None:
            raise RuntimeError(self._ended)
        while True:
            try:
                message = self._inbox.get(timeout=_POLL_S) if block else \
                    self._inbox.get_nowait()
            except queue.Empty:
                if not block:
                    return False
                continue
            if message is None:
                code = self._process.wait()
                self._ended = (f"frame renderer: the worker process ended (exit code {code}) "
                               "before sending every frame")
                raise RuntimeError(self._ended)
            break
        kind = message[0]
        if kind == "error":
            self._ended = f"frame renderer: the worker failed:\n{message[1]}"
            raise RuntimeError(self._ended)
        if kind == "ready":
            self._ready = True
        else:
            self._frames.append(message[1])
        return True

    def wait_ready(self) -> None:
        """Waits until the worker has built its rig and rendered once (timing starts after)."""
        while not self._ready:
            self._take(block=True)

    def wait(self) -> None:
        """Waits until the worker has sent every frame asked for so far."""
        while len(self._frames) < self._sent:
            self._take(block=True)

    def begin(self, context) -> None:
        """Starts an episode at `context` (its start): its first frame."""
        self.wait()  # (the last episode's, if not gathered)
        self._frames, self._sent = [], 0
        self._outbox.put(("begin",))
        self.frame(context)

    def frame(self, context) -> None:
        """Sends the frame of `context`'s time: the plant's positions in it."""
        q = self._plant.GetPositions(self._plant.GetMyContextFromRoot(context))
        self._outbox.put(("frame", q))
        self._sent += 1
        while self._take(block=False):
            pass

    def frames(self) -> dict:
        """{camera: (n, H, W, 3) uint8} of the episode's n frames, in order (waits for them)."""
        self.wait()
        return {name: np.stack([images[i] for images in self._frames])
                for i, name in enumerate(self.camera_names)}

    def cpu_seconds(self) -> float | None:
        """CPU time [s] the worker process has used so far (user + system, all its threads;
        None where /proc does not say)."""
        try:
            with open(f"/proc/{self._process.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            return None

    def close(self) -> None:
        for system in self._wrapped.values():
            try:
                del system.UpdateVisuals
            except AttributeError:
                pass
        self._wrapped = {}
        self._finalizer()


if __name__ == "__main__":
    main()
