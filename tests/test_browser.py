"""A real browser shows the cell: headless Chromium screenshots of live Meshcat and of a saved
Meshcat recording, compared with an empty Meshcat scene.

Needs Debian's `chromium` (`apt-get install -y chromium`); skipped without it.
"""

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from dipcom_drake.scenario import REPO_ROOT

CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="needs headless Chromium: apt-get install -y chromium")

WINDOW = (1024, 768)


class _DevTools:
    """Chromium driven over the DevTools protocol on a pipe (--remote-debugging-pipe: JSON
    messages ending in NUL on file descriptors 3 and 4), standard library only. Unlike
    --screenshot, which waits for the page's network to go idle (never, with live Meshcat's
    websocket), this screenshots after a fixed wall-clock wait."""

    def __init__(self, profile):
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        command = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                   "--disable-background-networking", "--enable-unsafe-swiftshader",
                   f"--user-data-dir={profile}", f"--window-size={WINDOW[0]},{WINDOW[1]}",
                   "--hide-scrollbars", "--remote-debugging-pipe", "about:blank"]

        def child_fds():  # the browser reads fd 3 and writes fd 4
            os.dup2(to_browser_r, 3)
            os.dup2(from_browser_w, 4)

        self._process = subprocess.Popen(command, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, pass_fds=(3, 4),
                                         preexec_fn=child_fds, start_new_session=True)
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer, self._next_id = b"", 0

    def call(self, method: str, timeout: float, session: str | None = None, **params) -> dict:
        import json
        import select

        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if session is not None:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._next_id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply["result"]
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._from_browser], [], [], left)[0]:
                raise TimeoutError(f"DevTools {method} gave no answer in {timeout} s")
            chunk = os.read(self._from_browser, 1 << 20)
            if not chunk:
                raise RuntimeError("Chromium closed the DevTools pipe")
            self._buffer += chunk

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=5)
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self._process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(self._process.pid, signal.SIGKILL)
            self._process.wait()
        for fd in (self._to_browser, self._from_browser):
            os.close(fd)


def _screenshot(url: str, path, tmp_path, wait: float = 8.0,
                timeout: float = 60.0) -> np.ndarray | None:
    """RGB screenshot (H, W, 3) of `url` taken `wait` seconds after it starts loading, in a
    fresh headless Chromium profile; None when the browser does not answer in `timeout` s."""
    import base64

    profile = tmp_path / f"profile_{path.stem}_{time.monotonic_ns()}"
    browser = _DevTools(profile)
    try:
        target = browser.call("Target.createTarget", timeout, url="about:blank")["targetId"]
        session = browser.call("Target.attachToTarget", timeout, targetId=target,
                               flatten=True)["sessionId"]
        browser.call("Emulation.setDeviceMetricsOverride", timeout, session, width=WINDOW[0],
                     height=WINDOW[1], deviceScaleFactor=1, mobile=False)
        browser.call("Page.navigate", timeout, session, url=url)
        time.sleep(wait)  # the page loads its scene over the websocket and renders
        shot = browser.call("Page.captureScreenshot", timeout, session, format="png")
    except TimeoutError:
        return None
    finally:
        browser.close()
    path.write_bytes(base64.b64decode(shot["data"]))
    image = cv2.imread(str(path))
    assert image is not None and image.shape[:2] == (WINDOW[1], WINDOW[0]), image.shape
    return image[:, :, ::-1].astype(int)


def _screenshot_showing_cell(url: str, name: str, empty: np.ndarray, tmp_path,
                             attempts: int = 3) -> dict:
    """Screenshots `url` until one shows the cell (at most `attempts`); the last measures."""
    measures = None
    for attempt in range(attempts):
        image = _screenshot(url, tmp_path / f"{name}_{attempt}.png", tmp_path)
        if image is not None:
            measures = _scene_measures(image, empty)
            if _shows_cell(measures):
                break
        time.sleep(2)
    return measures


def _scene_measures(image: np.ndarray, empty: np.ndarray) -> dict:
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return {
        "colours": len(np.unique(image.reshape(-1, 3), axis=0)),
        # Pixels that differ clearly from the empty Meshcat scene (grid, axes, background).
        "changed_fraction": float((np.abs(image - empty).max(axis=2) > 30).mean()),
        # The arms' blue-grey joint covers and the table's light wood.
        "arm_blue_pixels": int(((b > r + 40) & (b > g + 10)).sum()),
        "table_pixels": int(((r > b + 25) & (r > 150)).sum()),
    }


def _shows_cell(m: dict) -> bool:
    # Measured with the peg cell at 1024x768: about 3000 colours, 3.5 % changed, 1100 blue and
    # 19000 table pixels; the empty scene has about 650 colours, 160 blue and 200 warm pixels.
    return (m["colours"] > 1500 and m["changed_fraction"] > 0.01
            and m["arm_blue_pixels"] > 600 and m["table_pixels"] > 5000)


@pytest.fixture(scope="module")
def empty_scene(tmp_path_factory):
    """Screenshot of a Meshcat server with nothing added."""
    from pydrake.geometry import StartMeshcat

    tmp = tmp_path_factory.mktemp("empty_meshcat")
    meshcat = StartMeshcat()
    image = None
    for attempt in range(3):
        image = _screenshot(meshcat.web_url(), tmp / f"empty_{attempt}.png", tmp)
        if image is not None:
            break
    del meshcat
    assert image is not None, "headless Chromium did not screenshot an empty Meshcat page"
    assert not _shows_cell(_scene_measures(image, image))
    return image


def _simulate(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "dipcom_drake.simulate", *args], cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_live_meshcat_and_saved_recording_show_the_cell(empty_scene, tmp_path):
    # (a) Live: a held cell simulating; screenshot its Meshcat page once it runs. (The held cell
    # runs at 2-3x real time here, so 60 s ended before the screenshots did and Chromium found
    # no server; the process is terminated when the test is done.)
    process = _simulate("--task", "peg", "--policy", "hold", "--duration", "600", "--no-cameras")
    output, lock = [], threading.Lock()

    def read():
        for line in process.stdout:  # tqdm's carriage returns arrive as lines
            with lock:
                output.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        url, deadline = None, time.monotonic() + 180
        while time.monotonic() < deadline and process.poll() is None:
            with lock:
                text = "".join(output)
            match = re.search(r"Meshcat: (http://\S+)", text)
            url = match.group(1) if match else None
            # A step counted by the progress bar: the diagram is built and published.
            if url and re.search(r"\b[1-9]\d*/\d+ \[", text[match.end():]):
                break
            time.sleep(0.5)
        with lock:
            text = "".join(output)
        assert url is not None and process.poll() is None, f"simulate did not start: {text[-2000:]}"
        live = _screenshot_showing_cell(url, "live", empty_scene, tmp_path)
        assert live is not None and _shows_cell(live), \
            f"live Meshcat at {url} does not show the cell: {live}"
    finally:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        reader.join(timeout=5)

    # (b) A saved recording of a 1 s run, opened from disk (no server).
    html = tmp_path / "rollout.html"
    done = subprocess.run([sys.executable, "-m", "dipcom_drake.simulate", "--task", "peg",
                           "--policy", "hold", "--duration", "1", "--no-cameras",
                           "--record-html", str(html)], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=180)
    assert done.returncode == 0 and html.is_file(), done.stderr[-2000:]
    measures = _screenshot_showing_cell(html.as_uri(), "saved", empty_scene, tmp_path)
    assert measures is not None and _shows_cell(measures), \
        f"the saved recording does not show the cell: {measures}"

