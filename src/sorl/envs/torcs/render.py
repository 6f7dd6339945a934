"""``sorl torcs drive --render DIR``: screenshots of a real TORCS window under Xvfb.

``torcs-bin -r`` races have no window, so a rendered drive runs TORCS in its normal (menu) mode:

1. ``Xvfb`` on a free display (``-displayfd``), screen = the TORCS window (640x480 by default);
2. a private ``-l`` directory: the overlay's ``local`` plus ``config/screen.xml`` (window size),
   ``config/graph.xml`` (camera), ``config/sound.xml`` (sound off) and ``config/raceman/*.xml``
   whose ``quickrace.xml`` is sorl's one-driver race (sorlbridge, idx 0, the requested track)
   in ``normal`` display mode;
3. ``torcs-bin`` without ``-r`` on that display (Mesa's software GL), and synthetic Return key
   presses (``xdotool``) through splash → main menu → *Race* → the first race (ours) →
   *New Race*; each press waits for the previous screen to be drawn and stable;
4. the robot then waits for an SCR client as in every race:
   ``TorcsLaneKeepingEnv(render_mode="rgb_array")`` starts one such race per episode, drives it,
   and ``render()`` grabs the X screen (Pillow's ``ImageGrab`` over XCB).

The race runs at TORCS's real-time pace (≈ 45 steps/s). Every process is started in its own
process group under ``setpriv --pdeathsig KILL`` (:mod:`sorl.envs.torcs.procs`, the launcher's
process layer) and killed on exit (also at interpreter exit).
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import select
import shutil
import subprocess
import tempfile
import time
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from sorl.envs.torcs import procs
from sorl.envs.torcs.launcher import (
    TorcsProcess,
    copy_local,
    find_install,
    free_port,
    race_xml,
    release_port,
)  # fmt: skip

__all__ = [
    "CAMERAS",
    "INSTALL_RENDER_HINT",
    "RenderError",
    "WindowedTorcs",
    "XServer",
    "live_pids",
    "parse_camera",
    "prepare_local",
    "render_problems",
]

INSTALL_RENDER_HINT = "run scripts/install-render.sh (installs xvfb, xdotool, libgl1-mesa-dri)"

#: Named TORCS cameras as (camera list, camera in the list); the lists are TORCS's F1..F11 keys
#: (0..10). Checked on screenshots: "behind" is a chase view with the road ahead, "close" a near
#: chase view, "bonnet" the view over the bonnet, "side" beside the car, "top" from above, "tv"
#: the trackside TV cameras. ``"LIST/INDEX"`` (e.g. ``"0/2"``) names any other.
CAMERAS = {
    "behind": (1, 0), "close": (1, 2), "bonnet": (0, 2), "side": (2, 0), "top": (3, 0),
    "tv": (9, 0),
}  # fmt: skip


def parse_camera(spec: str) -> tuple[int, int]:
    """``(list, index)`` of a :data:`CAMERAS` name or ``"LIST/INDEX"``; ValueError otherwise."""
    if spec in CAMERAS:
        return CAMERAS[spec]
    m = re.fullmatch(r"(\d{1,2})/(\d{1,2})", spec)
    if not m or int(m[1]) > 10:
        raise ValueError(f"camera must be one of {', '.join(CAMERAS)} or LIST/INDEX (LIST 0-10), "
                         f"not {spec!r}")  # fmt: skip
    return int(m[1]), int(m[2])


class RenderError(RuntimeError):
    """The windowed TORCS could not be started or driven to a race."""


def render_problems() -> list[str]:
    """What is missing for ``--render``, as human lines (empty: all present)."""
    out = []
    if not shutil.which("Xvfb"):
        out.append("Xvfb not found (Debian package xvfb)")
    if not shutil.which("xdotool"):
        out.append("xdotool not found (Debian package xdotool)")
    if not glob.glob("/usr/lib/*/dri/swrast_dri.so") + glob.glob("/usr/lib/dri/swrast_dri.so"):
        out.append("Mesa's software GL driver swrast_dri.so not found "
                   "(Debian package libgl1-mesa-dri)")  # fmt: skip
    try:
        from PIL import features

        if not features.check("xcb"):
            out.append("Pillow was built without XCB (ImageGrab cannot read an X display)")
    except ImportError:
        out.append("Pillow not installed (pip install pillow)")
    return out


# -- processes --------------------------------------------------------------------------------
def live_pids() -> list[int]:
    """PIDs of Xvfb/torcs-bin processes started by this Python process and still running."""
    return procs.live_pids()


# -- X server ---------------------------------------------------------------------------------
class XServer:
    """An ``Xvfb`` on a free display number; :meth:`grab` returns the screen as a PIL image."""

    def __init__(self, width: int = 640, height: int = 480, timeout: float = 10.0) -> None:
        if not shutil.which("Xvfb"):
            raise RenderError(f"Xvfb not found; {INSTALL_RENDER_HINT}")
        self.size = (width, height)
        rfd, wfd = os.pipe()
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 -- lives as long as the server
        try:
            self.proc = procs.spawn(
                ["Xvfb", "-displayfd", str(wfd), "-screen", "0", f"{width}x{height}x24",
                 "-nolisten", "tcp", "-noreset"],
                pass_fds=(wfd,), stdout=self._log, stderr=subprocess.STDOUT,
            )  # fmt: skip
        finally:
            os.close(wfd)
        self._finalizer = weakref.finalize(self, procs.kill, self.proc, 2.0)
        data = b""
        deadline = time.monotonic() + timeout
        try:
            while not data.endswith(b"\n"):
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    self._give_up()
                if select.select([rfd], [], [], min(left, 0.1))[0]:
                    chunk = os.read(rfd, 64)
                    if not chunk:  # closed without a display number: Xvfb failed
                        with contextlib.suppress(subprocess.TimeoutExpired):
                            self.proc.wait(timeout=1)
                        self._give_up()
                    data += chunk
        finally:
            os.close(rfd)
        self.display = f":{int(data)}"

    def _give_up(self) -> None:
        out = self.output()
        status = self.proc.poll()
        self.close()
        raise RenderError(
            "Xvfb did not start" + (f" (exit status {status})" if status is not None else "")
            + (f": {out}" if out else "")
        )  # fmt: skip

    @property
    def pid(self) -> int:
        return self.proc.pid

    def output(self) -> str:
        """The tail of Xvfb's output (empty once closed)."""
        if self._log.closed:
            return ""
        self._log.seek(0)
        return self._log.read()[-1500:].decode("utf-8", "replace").strip()

    def grab(self) -> Any:
        """The whole screen (RGB PIL image); one retry if the X connection fails."""
        from PIL import ImageGrab

        try:
            return ImageGrab.grab(xdisplay=self.display).convert("RGB")
        except OSError:
            time.sleep(0.05)
            return ImageGrab.grab(xdisplay=self.display).convert("RGB")

    def close(self) -> None:
        """Stop the server (idempotent)."""
        self._finalizer()
        self._log.close()


def _small(img: Any) -> np.ndarray:
    return np.asarray(img.resize((160, 120)), dtype=np.float32)


# -- windowed TORCS ---------------------------------------------------------------------------
def _set_attnum(xml: str, name: str, value: str) -> str:
    return re.sub(rf'(<attnum name="{name}" val=")[^"]*(")', rf"\g<1>{value}\g<2>", xml, count=1)


def prepare_local(
    install: Any,
    track: Any,
    dest: Path,
    *,
    size: tuple[int, int] = (640, 480),
    camera: str = "behind",
    fuel: bool = False,
    damage: bool = False,
    start_m: float = 25.0,
) -> Path:
    """Write the private ``-l`` directory of a windowed quick race on ``track`` (``fuel``,
    ``damage`` and ``start_m`` as in a headless race); returns it."""
    local = copy_local(install, dest)
    cfg, sys_cfg = local / "config", install.data / "config"
    (cfg / "raceman").mkdir(parents=True, exist_ok=True)
    screen = (sys_cfg / "screen.xml").read_text()
    screen = _set_attnum(_set_attnum(screen, "x", str(size[0])), "y", str(size[1]))
    screen = re.sub(r'(<attstr name="fullscreen"[^>]*val=")[^"]*"', r'\g<1>no"', screen)
    (cfg / "screen.xml").write_text(screen)
    head, cam = parse_camera(camera)
    graph = (sys_cfg / "graph.xml").read_text()
    mode = (f'<section name="Display Mode">\n    <section name="0">\n'
            f'      <attnum name="camera" val="{cam}"/>\n'
            f'      <attnum name="camera head list" val="{head}"/>\n    </section>')  # fmt: skip
    graph = graph.replace('<section name="Display Mode">', mode, 1)
    (cfg / "graph.xml").write_text(graph)
    sound = (sys_cfg / "sound.xml").read_text()
    sound = re.sub(r'(<attstr name="(?:state|enable)" val=")[^"]*"', r'\g<1>disabled"', sound)
    (cfg / "sound.xml").write_text(sound)
    # TORCS lists the race types of the data dir and opens their local copies (a missing one
    # crashes the menu), so all are copied; ours replaces the quick race and sorts first.
    for f in (sys_cfg / "raceman").glob("*.xml"):
        shutil.copyfile(f, cfg / "raceman" / f.name)
    race = race_xml(track, fuel=fuel, damage=damage, start_m=start_m, display_mode="normal",
                    priority=1)  # fmt: skip
    (cfg / "raceman" / "quickrace.xml").write_text(race)
    return local


class WindowedTorcs:
    """``torcs-bin`` in its menu mode on an :class:`XServer`, driven to a race on ``track``.

    After :meth:`start` the sorlbridge robot listens on :attr:`port` like in any race; connect
    with ``TorcsLaneKeepingEnv(server=f"127.0.0.1:{port}")``, or let
    ``TorcsLaneKeepingEnv(render_mode="rgb_array")`` run one. ``fuel``, ``damage`` and
    ``start_m`` are the race's, as in a headless race.
    """

    def __init__(
        self,
        track: Any,
        *,
        size: tuple[int, int] = (640, 480),
        camera: str = "behind",
        reply_timeout_ms: int = 10000,
        max_timeouts: int = 3,
        menu_timeout: float = 30.0,
        fuel: bool = False,
        damage: bool = False,
        start_m: float = 25.0,
    ) -> None:
        self.install = find_install()
        self.race = {"fuel": fuel, "damage": damage, "start_m": start_m}
        self.track = track
        self.size = size
        self.camera = camera
        self.reply_timeout_ms = reply_timeout_ms
        self.max_timeouts = max_timeouts
        self.menu_timeout = menu_timeout
        self._tmp = Path(tempfile.mkdtemp(prefix="sorl-torcs-render-"))
        self._rm = weakref.finalize(self, shutil.rmtree, self._tmp, True)
        self.port = free_port()
        self.x: XServer | None = None
        self.torcs: TorcsProcess | None = None
        self.proc: subprocess.Popen[bytes] | None = None  #: ``torcs.proc``
        self.window: str | None = None
        self.menu_frames: list[Any] = []  #: a screenshot of each menu screen passed

    @property
    def workdir(self) -> Path:
        """The private directory (``local/``, ``torcs.log``); removed by :meth:`close`."""
        return self._tmp

    # .. processes .............................................................................
    def start(self) -> None:
        """Start Xvfb and TORCS and drive the menus to the race (the robot then listens)."""
        local = prepare_local(self.install, self.track, self._tmp, size=self.size,
                              camera=self.camera, **self.race)  # fmt: skip
        for attempt in range(3):  # another X server may take the display number first
            try:
                self.x = XServer(*self.size)
                break
            except RenderError:
                if attempt == 2:
                    raise
        self.torcs = TorcsProcess(
            self.install, None, local, self.port, self.reply_timeout_ms, self._tmp / "torcs.log",
            {"SORL_BRIDGE_MAX_TIMEOUTS": str(int(self.max_timeouts)), "DISPLAY": self.x.display,
             "LIBGL_ALWAYS_SOFTWARE": "1", "vblank_mode": "0", "XAUTHORITY": None},
        )  # fmt: skip
        self.proc = self.torcs.proc
        self._menus()

    def output(self, limit: int = 1500) -> str:
        """The tail of TORCS's stdout+stderr."""
        return "" if self.torcs is None else self.torcs.output(limit).strip()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def close(self) -> None:
        """Kill TORCS and Xvfb, release the port, remove the temp dir (idempotent)."""
        if self.torcs is not None:
            self.torcs.kill()
        if self.x is not None:
            self.x.close()
        release_port(self.port)
        self._rm()

    def __enter__(self) -> WindowedTorcs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # .. menus .................................................................................
    def _fail(self, what: str) -> RenderError:
        code = None if self.proc is None else self.proc.poll()
        status = "" if code is None else f" (torcs-bin exited with status {code})"
        out = self.output()
        return RenderError(f"{what}{status}" + (f"; TORCS said: {out}" if out else ""))

    def _xdotool(self, *args: str) -> str:
        assert self.x is not None
        r = subprocess.run(
            ["xdotool", *args], env={**os.environ, "DISPLAY": self.x.display},
            capture_output=True, timeout=10, check=False,
        )  # fmt: skip
        return r.stdout.decode().strip()

    def _wait_screen(self, previous: np.ndarray | None, deadline: float, what: str) -> np.ndarray:
        """Wait until the screen shows something new (not black, not ``previous``) and has
        stopped changing; returns it (small)."""
        assert self.x is not None
        last = None
        while True:
            if not self.alive():
                raise self._fail(f"TORCS died while waiting for {what}")
            if time.monotonic() > deadline:
                raise self._fail(f"timed out waiting for {what}")
            img = self.x.grab()
            cur = _small(img)
            new = cur.std() > 8.0 and (previous is None or np.abs(cur - previous).mean() > 6.0)
            if new and last is not None and np.abs(cur - last).mean() < 0.5:
                self.menu_frames.append(img)
                return cur
            last = cur if new else None
            time.sleep(0.15)

    def _menus(self) -> None:
        deadline = time.monotonic() + self.menu_timeout
        while not (win := self._xdotool("search", "--name", "torcs-bin")):
            if not self.alive():
                raise self._fail("TORCS exited before opening its window")
            if time.monotonic() > deadline:
                raise self._fail("timed out waiting for the TORCS window")
            time.sleep(0.1)
        self.window = win.split()[-1]
        # splash -> main menu (Race) -> race types (ours first) -> our race (New Race) -> race.
        # The splash also leaves by itself after ~7 s: Return is pressed as soon as it is drawn.
        screen = None
        for what in ("the splash screen", "the main menu", "the race menu", "our race's menu"):
            screen = self._wait_screen(screen, deadline, what)
            self._xdotool("key", "--window", self.window, "Return")
