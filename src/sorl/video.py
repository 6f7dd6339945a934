"""Videos of a driving agent: rendered frames with an overlay, written as MP4 or GIF.

The overlay of each frame shows what the agent saw and did at that step: step and simulated
time, speed, distance raced, return so far, the executed steer / throttle / brake as bars, the
NA function's danger D of the step's pair, and, when the survival gate executed the avoidance
action instead of the policy's, a red frame and the word AVOID.

MP4 goes through imageio-ffmpeg (its bundled ffmpeg; the ``video`` extra), GIF through Pillow.
Files are written under a temporary name and renamed when complete, so a crashed recording
never leaves a truncated file under the name asked for.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "AVOID_RGB",
    "FORMATS",
    "EpisodeRecorder",
    "FrameInfo",
    "VideoWriter",
    "check_video_path",
    "frame_info",
    "overlay",
    "read_video",
    "recorder_for",
    "replay",
    "side_by_side",
]

FORMATS = (".mp4", ".gif")
#: The colour of the frame drawn around a step whose action was the avoidance action.
AVOID_RGB = (230, 30, 30)
_PANEL_RGB = (12, 12, 16)
_BORDER = 6
_VIDEO_HINT = "install the video extra (scripts/setup.sh installs it: pip install 'sorl[video]')"


def check_video_path(path: str | Path) -> Path:
    """``path`` as a Path if its extension is one of :data:`FORMATS` and its folder can be
    made; ValueError naming the fix otherwise."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise ValueError(f"video file {str(p)!r} must end in {' or '.join(FORMATS)}")
    if p.exists() and p.is_dir():
        raise ValueError(f"video file {str(p)!r} is a directory; name a file")
    return p


@dataclass
class FrameInfo:
    """What the overlay draws for one frame (None: not known, not drawn)."""

    step: int
    dt: float = 0.02  #: simulated seconds per step
    speed_kmh: float | None = None
    distance_m: float | None = None
    ret: float | None = None
    action: Sequence[float] | None = None  #: executed action, env units
    action_names: tuple[str, ...] = ("steer", "throttle", "brake")
    danger: float | None = None
    fired: bool = False
    title: str = ""


def _font(size: int) -> Any:
    from PIL import ImageFont

    try:  # Pillow >= 10.1 ships a scalable default font
        return ImageFont.load_default(size=size)
    except TypeError:  # pragma: no cover - older Pillow
        return ImageFont.load_default()


_FONTS: dict[int, Any] = {}


def overlay(frame: np.ndarray, info: FrameInfo) -> np.ndarray:
    """``frame`` (uint8 H x W x 3) with ``info`` drawn on it; a new array."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.ascontiguousarray(frame, dtype=np.uint8))
    w, h = img.size
    size = max(10, min(18, h // 32))
    font = _FONTS.setdefault(size, _font(size))
    lines = [info.title] if info.title else []
    lines.append(f"step {info.step}  t {info.step * info.dt:5.1f} s")
    if info.speed_kmh is not None:
        lines.append(f"speed {info.speed_kmh:6.1f} km/h")
    if info.distance_m is not None:
        lines.append(f"raced {info.distance_m:7.1f} m")
    if info.ret is not None:
        lines.append(f"return {info.ret:10.1f}")
    bars: list[tuple[str, float, float, float, tuple[int, int, int]]] = []
    if info.action is not None:
        for name, v in zip(info.action_names, info.action, strict=False):
            lo = 0.0 if name in ("throttle", "brake") else -1.0
            colour = {"throttle": (60, 200, 90), "brake": (230, 70, 60)}.get(name, (90, 160, 240))
            bars.append((name, float(v), lo, 1.0, colour))
    if info.danger is not None and math.isfinite(info.danger):
        bars.append(("D", float(info.danger), 0.0, 1.0, (250, 170, 40)))
    line_h = size + 4
    bar_w = max(60, w // 6)
    label_w = int(size * 4.2)
    panel_w = max(label_w + bar_w + int(size * 3.5), int(size * 10.5))
    panel_h = line_h * (len(lines) + len(bars)) + 8
    base = img.convert("RGBA")
    shade = Image.new("RGBA", base.size, (0, 0, 0, 0))
    ImageDraw.Draw(shade).rectangle((0, 0, panel_w, panel_h), fill=(*_PANEL_RGB, 190))
    img = Image.alpha_composite(base, shade).convert("RGB")
    d = ImageDraw.Draw(img)
    y = 4
    for text in lines:
        d.text((6, y), text, fill=(255, 255, 255), font=font)
        y += line_h
    for name, v, lo, hi, colour in bars:
        d.text((6, y), name, fill=(255, 255, 255), font=font)
        x0, x1 = 6 + label_w, 6 + label_w + bar_w
        top, bottom = y + 2, y + size
        d.rectangle((x0, top, x1, bottom), outline=(200, 200, 200))
        frac = (min(max(v, lo), hi) - lo) / (hi - lo)
        zero = x0 + (x1 - x0) * (-lo / (hi - lo))
        xv = x0 + (x1 - x0) * frac
        if abs(xv - zero) >= 1:
            d.rectangle((min(zero, xv), top + 1, max(zero, xv), bottom - 1), fill=colour)
        d.text((x1 + 4, y), f"{v:+.2f}" if lo < 0 else f"{v:.2f}", fill=(255, 255, 255),
               font=font)  # fmt: skip
        y += line_h
    if info.fired:
        for i in range(_BORDER):
            d.rectangle((i, i, w - 1 - i, h - 1 - i), outline=AVOID_RGB)
        tw = int(d.textlength("AVOID", font=font)) + 12
        d.rectangle((w - tw - _BORDER - 4, _BORDER + 2, w - _BORDER - 4, _BORDER + line_h + 4),
                    fill=AVOID_RGB)  # fmt: skip
        d.text((w - tw - _BORDER + 2, _BORDER + 4), "AVOID", fill=(255, 255, 255), font=font)
    return np.asarray(img, dtype=np.uint8)


class VideoWriter:
    """Frames to ``path`` (.mp4 at ``fps``; .gif at ``fps / gif_every``, frames scaled to at
    most ``gif_width`` pixels wide). :meth:`close` renames the finished file into place and
    returns the number of frames written; :meth:`abort` deletes it."""

    def __init__(self, path: str | Path, fps: float = 50.0, *, gif_every: int = 2,
                 gif_width: int = 480) -> None:  # fmt: skip
        self.path = check_video_path(path)
        self.fps = float(fps)
        self.kind = self.path.suffix.lower()
        self.frames = 0
        self._tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self._gif: list[Any] = []
        self._gif_every = max(1, int(gif_every))
        self._gif_width = int(gif_width)
        self._mp4: Any = None
        self._size: tuple[int, int] | None = None
        if self.kind == ".mp4":
            try:
                import imageio_ffmpeg  # noqa: F401
            except ImportError:
                raise ImportError(f"writing {self.path.name} needs imageio-ffmpeg; "
                                  f"{_VIDEO_HINT}") from None  # fmt: skip
        self.path.parent.mkdir(parents=True, exist_ok=True)

    @property
    def file_fps(self) -> float:
        """Frames per second of the file (a GIF keeps every ``gif_every``-th frame)."""
        return self.fps / self._gif_every if self.kind == ".gif" else self.fps

    def add(self, frame: np.ndarray) -> None:
        """Append one uint8 (H, W, 3) frame (every frame the same size)."""
        f = np.ascontiguousarray(frame, dtype=np.uint8)
        if f.ndim != 3 or f.shape[2] != 3:
            raise ValueError(f"a video frame must be (height, width, 3), not {f.shape}")
        size = (f.shape[1], f.shape[0])
        if self._size is None:
            self._size = size
        elif size != self._size:
            raise ValueError(f"frame size {size} differs from the video's {self._size}")
        if self.kind == ".mp4":
            if self._mp4 is None:
                import imageio_ffmpeg

                # yuv420p so that every player (and browsers) plays it; even sizes for it
                self._mp4 = imageio_ffmpeg.write_frames(
                    str(self._tmp), size, fps=self.fps, codec="libx264", pix_fmt_out="yuv420p",
                    macro_block_size=2, quality=7, ffmpeg_log_level="error",
                )  # fmt: skip
                self._mp4.send(None)
            self._mp4.send(f)
        elif self.frames % self._gif_every == 0:
            from PIL import Image

            img = Image.fromarray(f)
            if img.width > self._gif_width:
                img = img.resize((self._gif_width, round(img.height * self._gif_width / img.width)))
            self._gif.append(img)
        self.frames += 1

    def close(self) -> int:
        """Finish the file and move it into place; the number of frames added (0: no file)."""
        if self.kind == ".mp4":
            if self._mp4 is not None:
                self._mp4.close()
                self._mp4 = None
        elif self._gif:
            ms = round(1000.0 * self._gif_every / self.fps)
            first, *rest = (im.quantize(palette=self._palette(), dither=0) for im in self._gif)
            # one palette for every frame lets the encoder store only what changed: ~10x
            # smaller than a palette per frame
            first.save(self._tmp, format="GIF", save_all=True, append_images=rest, duration=ms,
                       loop=0, optimize=True)  # fmt: skip
            self._gif = []
        if self.frames and self._tmp.exists():
            os.replace(self._tmp, self.path)
        else:  # no frame (the episode never started): no file, and no partial one left
            self._tmp.unlink(missing_ok=True)
        return self.frames

    def _palette(self) -> Any:
        """A 256-colour palette of up to 8 frames spread over the clip (and the AVOID red)."""
        from PIL import Image

        picks = self._gif[:: max(1, len(self._gif) // 8)][:8]
        w, h = picks[0].size
        sheet = Image.new("RGB", (w, h * len(picks) + 4), AVOID_RGB)
        for i, im in enumerate(picks):
            sheet.paste(im, (0, 4 + i * h))
        return sheet.quantize(colors=256, dither=0)

    def abort(self) -> None:
        """Stop and delete the partial file (nothing under :attr:`path` is touched)."""
        if self._mp4 is not None:
            with contextlib.suppress(Exception):  # ffmpeg may already be gone
                self._mp4.close()
            self._mp4 = None
        self._gif = []
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def read_video(path: str | Path) -> list[np.ndarray]:
    """Every frame of an MP4 or GIF written by :class:`VideoWriter`, uint8 (H, W, 3)."""
    p = Path(path)
    if p.suffix.lower() == ".gif":
        from PIL import Image, ImageSequence

        with Image.open(p) as im:
            frames = ImageSequence.Iterator(im)
            return [np.asarray(f.convert("RGB"), dtype=np.uint8) for f in frames]
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(p))
    meta = next(reader)
    w, h = meta["size"]
    return [np.frombuffer(b, np.uint8).reshape(h, w, 3).copy() for b in reader]


class EpisodeRecorder:
    """Renders ``env`` after its reset and every step, draws the overlay, and writes each frame
    to ``writers``; the observer of :func:`sorl.training.evaluation.evaluate` and
    ``sorl torcs drive``.

    ``danger`` (obs, action) -> D gives the overlay's D where the gate did not report one (an
    ungated evaluation of a survival agent). ``clip`` = (from, to) metres raced keeps only the
    frames in that stretch (where the env reports a distance).
    """

    def __init__(
        self,
        env: Any,
        writers: Sequence[VideoWriter],
        *,
        title: str = "",
        danger: Callable[[np.ndarray, np.ndarray], float] | None = None,
        clip: tuple[float, float] | None = None,
        action_names: tuple[str, ...] = ("steer", "throttle", "brake"),
    ) -> None:
        self.env = env
        self.writers = list(writers)
        self.title = title
        self.danger = danger
        self.clip = clip
        self.action_names = action_names
        self.episode = 0
        self._step = 0
        self._ret = 0.0
        self.fired = 0  #: frames marked AVOID

    def _title(self) -> str:
        ep = f"episode {self.episode + 1}"
        return f"{self.title}  {ep}" if self.title else ep

    def _write(self, info: FrameInfo) -> None:
        if self.clip is not None and info.distance_m is not None:
            lo, hi = self.clip
            if not lo <= info.distance_m <= hi:
                return
        frame = self.env.render()
        if frame is None:
            raise RuntimeError("env.render() returned None: make the env with "
                               "render_mode='rgb_array'")  # fmt: skip
        out = overlay(np.asarray(frame), info)
        for w in self.writers:
            w.add(out)
        self.fired += info.fired

    def reset(self, episode: int, obs: np.ndarray, info: dict[str, Any]) -> None:
        """After ``env.reset``: the race's first frame."""
        self.episode, self._step, self._ret = episode, 0, 0.0
        self._write(frame_info(0, info, 0.0, self._title()))

    def step(
        self, obs: np.ndarray, action: np.ndarray, reward: float, info: dict[str, Any],
        gate: dict[str, Any],
    ) -> None:  # fmt: skip
        """After ``env.step(action)`` from ``obs``; ``gate`` has the gate's ``danger`` and
        ``fired`` where the action went through it."""
        self._step += 1
        self._ret += float(reward)
        d = gate.get("danger")
        if d is None and self.danger is not None:
            d = float(self.danger(obs, action))
        self._write(frame_info(self._step, info, self._ret, self._title(), action,
                               self.action_names, d, bool(gate.get("fired", False))))  # fmt: skip

    def close(self) -> list[dict[str, Any]]:
        """Finish every file; per file its ``path``, ``frames``, ``fps`` and ``avoid`` (the
        frames marked AVOID)."""
        return [{"path": str(w.path), "frames": w.close(), "fps": w.file_fps,
                 "avoid": self.fired} for w in self.writers]  # fmt: skip

    def abort(self) -> None:
        """Delete every partial file."""
        for w in self.writers:
            w.abort()


def recorder_for(
    env: Any,
    paths: Sequence[str | Path],
    agent: Any = None,
    *,
    title: str = "",
    clip: tuple[float, float] | None = None,
) -> EpisodeRecorder:
    """An :class:`EpisodeRecorder` writing ``paths`` at ``env``'s ``render_fps``; with a
    survival ``agent``, D of each executed pair is drawn where the gate reports none."""
    fps = float((getattr(env, "metadata", None) or {}).get("render_fps") or 30)
    danger = None
    danger_of = getattr(getattr(agent, "layer", None), "danger_of", None)  # the survival layer's
    if danger_of is not None:

        def danger(obs: np.ndarray, act: np.ndarray) -> float:
            return float(np.asarray(danger_of(agent, obs, act)).reshape(-1)[0])

    writers = [VideoWriter(p, fps) for p in paths]
    return EpisodeRecorder(env, writers, title=title, danger=danger, clip=clip)


def _get(s: dict[str, Any], key: str, default: Any = None) -> float | None:
    v = s.get(key, default)
    return None if v is None else float(v)


def frame_info(
    step: int, info: dict[str, Any], ret: float, title: str, action: Any = None,
    action_names: tuple[str, ...] = ("steer", "throttle", "brake"), danger: float | None = None,
    fired: bool = False,
) -> FrameInfo:  # fmt: skip
    """The overlay of a step from the env's ``info`` (TORCS's sensors, where present) and what
    the agent did; actions of another size than ``action_names`` are named a0, a1, ..."""
    s = info.get("sensors") or {}
    a = names = None
    if action is not None:
        a = tuple(float(v) for v in np.asarray(action, np.float64).reshape(-1))
        names = action_names if len(action_names) == len(a) else tuple(
            f"a{i}" for i in range(len(a)))  # fmt: skip
    return FrameInfo(step, speed_kmh=_get(s, "speedX"),
                     distance_m=_get(s, "distRaced", info.get("distance")), ret=ret, action=a,
                     action_names=names or action_names, danger=danger, fired=fired,
                     title=title)  # fmt: skip


def replay(
    trace: dict[str, np.ndarray],
    env_kwargs: dict[str, Any],
    sink: Callable[[np.ndarray], Any],
    *,
    steps: tuple[int, int] | None = None,
    title: str = "",
    size: tuple[int, int] = (640, 480),
    camera: str = "behind",
) -> dict[str, Any]:
    """Drive a traced TORCS episode again in a window, from its executed actions
    (``trace["action"]``, as :class:`sorl.training.traces.Trace` saves ``traces/*.npz``),
    passing the overlaid frame of each step in ``steps`` = (first, last) (None: all, with the
    reset's) to ``sink``; returns ``{"steps", "matched", "max_speed_diff"}``: whether the
    replay's speed equalled the trace's at every step driven (TORCS is deterministic: on the
    lineage's setting it does, bit for bit; docs/torcs.md). D and the gate's firings are the
    trace's."""
    from sorl.envs.torcs.env import TorcsLaneKeepingEnv

    actions = np.asarray(trace["action"], np.float32)
    n = len(actions)
    lo, hi = (0, n) if steps is None else (max(0, int(steps[0])), min(n, int(steps[1])))
    kw = {k: v for k, v in env_kwargs.items() if k != "max_episode_steps"}
    env = TorcsLaneKeepingEnv(max_episode_steps=None, render_mode="rgb_array", render_size=size,
                              camera=camera, **kw)  # fmt: skip
    speed = np.asarray(trace.get("speed", np.full(n, np.nan)), np.float64)
    danger = np.asarray(trace.get("danger", np.full(n, np.nan)), np.float64)
    fired = np.asarray(trace.get("fired", np.zeros(n)), np.float64)
    worst, ret, k = 0.0, 0.0, 0
    try:
        _, info = env.reset()
        if lo == 0:
            sink(overlay(env.render(), frame_info(0, info, 0.0, title)))
        for k in range(hi):
            _, r, term, trunc, info = env.step(actions[k])
            ret += float(r)
            s = info.get("sensors") or {}
            if math.isfinite(speed[k]):
                worst = max(worst, abs(float(s.get("speedX", math.nan)) - speed[k]))
            if k + 1 > lo:
                sink(overlay(env.render(), frame_info(k + 1, info, ret, title, actions[k],
                                                      danger=float(danger[k]),
                                                      fired=bool(fired[k]))))  # fmt: skip
            if term or trunc:
                break
    finally:
        env.close()
    matched = not math.isnan(worst) and worst == 0.0
    return {"steps": (lo, k + 1), "matched": matched, "max_speed_diff": worst}


def side_by_side(clips: Sequence[Sequence[np.ndarray]], width: int = 320) -> list[np.ndarray]:
    """Frames of ``clips`` next to each other, each scaled to ``width`` pixels wide; a clip that
    ends first holds its last frame, darkened."""
    from PIL import Image

    def scale(f: np.ndarray) -> np.ndarray:
        img = Image.fromarray(np.ascontiguousarray(f, dtype=np.uint8))
        return np.asarray(img.resize((width, round(img.height * width / img.width))), np.uint8)

    small = [[scale(f) for f in c] for c in clips if len(c)]
    if not small:
        return []
    h = max(c[0].shape[0] for c in small)
    out = []
    for i in range(max(len(c) for c in small)):
        row = []
        for c in small:
            f = c[min(i, len(c) - 1)]
            if i >= len(c):
                f = (f * 0.45).astype(np.uint8)
            if f.shape[0] < h:
                f = np.vstack([f, np.zeros((h - f.shape[0], width, 3), np.uint8)])
            row.append(f)
        out.append(np.hstack(row))
    return out
