"""Installed TORCS tracks: listing, name resolution, length, and the outline in global coordinates.

A track is ``tracks/<category>/<name>/<name>.xml`` under the TORCS data directory. Its geometry
is a ring of segments (straights, and left/right arcs whose radius may change linearly: spirals).
:func:`track_outline` rebuilds it the way TORCS's track loader (``track4.cpp``) does: the right
edge starts at (0, 0) heading along +x, each segment advances the edges, and at the end every
coordinate is shifted so that the bounding box of track, borders and sides starts at (0, 0).
The result matches the car's ``x y`` reported by sorlbridge (see ``tests/torcs``).
"""

from __future__ import annotations

import functools
import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "TrackInfo",
    "TrackOutline",
    "corners",
    "data_dir",
    "list_tracks",
    "resolve_track",
    "track_outline",
]

#: Where Debian's ``torcs-data`` puts the data; override with ``SORL_TORCS_DATA``.
DEFAULT_DATA_DIR = Path("/usr/share/games/torcs")

# TORCS's unit table (tgf/params.cpp), SI results: lengths in m, angles in rad.
_UNITS = {
    "m": 1.0, "M": 1.0, "km": 1000.0, "cm": 0.01, "mm": 0.001, "ft": 0.304801,
    "feet": 0.304801, "in": 0.0254, "inch": 0.0254, "inches": 0.0254,
    "deg": math.pi / 180.0, "rad": 1.0, "%": 0.01,
}  # fmt: skip


def data_dir() -> Path:
    """The TORCS data directory (``$SORL_TORCS_DATA`` or ``/usr/share/games/torcs``)."""
    return Path(os.environ.get("SORL_TORCS_DATA", DEFAULT_DATA_DIR))


@dataclass(frozen=True)
class TrackInfo:
    """One installed track."""

    category: str  #: e.g. ``road``
    name: str  #: e.g. ``g-track-1``
    title: str  #: the human name in the track's header, e.g. ``CG Speedway number 1``
    length: float  #: length of the centre line, m
    width: float  #: width of the main track, m
    path: Path  #: the track XML

    @property
    def id(self) -> str:
        """``category/name``, as TORCS's race files name tracks."""
        return f"{self.category}/{self.name}"


@dataclass(frozen=True)
class TrackOutline:
    """The track's centre line and edges sampled along the track, TORCS global frame (m).

    Arrays have shape ``(n, 2)`` (x, y); ``s`` is the distance from the start line along the
    centre line. The last sample repeats the first position (closed ring) up to the loader's
    float rounding. ``left``/``right`` are the edges of the main track (``trackPos`` ±1).
    """

    s: np.ndarray
    centre: np.ndarray
    left: np.ndarray
    right: np.ndarray
    length: float
    width: float


# -- XML --------------------------------------------------------------------------------------
_DOCTYPE = re.compile(r"<!DOCTYPE.*?\]>|<!DOCTYPE[^>]*>", re.S)
_ENTITY_REF = re.compile(r"&[A-Za-z][\w.-]*;")


def _load_xml(path: Path) -> ET.Element:
    # TORCS files include external entities (surfaces, objects) that expat will not fetch and
    # the geometry does not need: drop the DOCTYPE and the references.
    text = path.read_text(encoding="utf-8", errors="replace")
    text = _ENTITY_REF.sub("", _DOCTYPE.sub("", text, count=1))
    return ET.fromstring(text)


def _section(elem: ET.Element | None, *names: str) -> ET.Element | None:
    for name in names:
        if elem is None:
            return None
        key = name.lower()  # TORCS matches section names case-insensitively
        elem = next(
            (c for c in elem if c.tag == "section" and c.get("name", "").lower() == key), None
        )
    return elem


def _num(elem: ET.Element | None, name: str, default: float) -> float:
    if elem is None:
        return default
    for c in elem:
        if c.tag == "attnum" and c.get("name") == name:
            val = float(c.get("val", "nan"))
            return val * _UNITS.get(c.get("unit", ""), 1.0)
    return default


def _str(elem: ET.Element | None, name: str, default: str) -> str:
    if elem is None:
        return default
    for c in elem:
        if c.tag == "attstr" and c.get("name") == name:
            return c.get("val", default)
    return default


# -- geometry ---------------------------------------------------------------------------------
@dataclass
class _Piece:
    """One loader segment (a curve split into profile steps gives several)."""

    kind: str  # str | lft | rgt
    xr: float  # right edge at the start
    yr: float
    alf: float  # heading at the start, rad
    length: float  # along the centre line
    radius: float  # centre-line radius (curves)
    arc: float  # turned angle (curves), rad
    side_w: tuple[float, float, float, float]  # (right start, right end, left start, left end)
    border_w: tuple[float, float]  # (right, left)


def _pieces(root: ET.Element) -> tuple[list[_Piece], float]:
    main = _section(root, "Main Track")
    if main is None:
        raise ValueError("track XML has no 'Main Track' section")
    width = _num(main, "width", 15.0)
    wi2 = width / 2.0
    global_step = _num(main, "profil steps length", 0.0)
    # Version-4 tracks list segments under "Track Segments", version-3 ones under "segments".
    segs = _section(main, "Track Segments")
    if segs is None:
        segs = _section(main, "segments")
    if segs is None:
        raise ValueError("track XML has no 'Track Segments'")
    side_end = [_num(_section(main, n), "width", 0.0) for n in ("Right Side", "Left Side")]
    border = [_num(_section(main, n), "width", 0.0) for n in ("Right Border", "Left Border")]

    xr, yr, xl, yl, alf = 0.0, 0.0, 0.0, width, 0.0
    out: list[_Piece] = []
    for seg in segs:
        if seg.tag != "section":
            continue
        kind = _str(seg, "type", "")
        if kind == "str":
            length = _num(seg, "lg", 0.0)
            radius = radius_end = arc = 0.0
        elif kind in ("lft", "rgt"):
            radius = _num(seg, "radius", 0.0)
            radius_end = _num(seg, "end radius", radius)
            arc = _num(seg, "arc", 0.0)
            length = (radius + radius_end) / 2.0 * arc
        else:
            continue
        # Side and border widths carry over from the previous segment unless overridden.
        sw_ew: list[tuple[float, float]] = []
        for i, side in enumerate(("Right Side", "Left Side")):
            sec = _section(seg, side)
            sw = _num(sec, "start width", side_end[i])
            w = _num(sec, "width", sw)
            ew = _num(sec, "end width", w)
            side_end[i] = ew
            sw_ew.append((sw, ew))
        for i, name in enumerate(("Right Border", "Left Border")):
            border[i] = _num(_section(seg, name), "width", border[i])

        # The loader splits segments into profile steps; for spirals that changes the geometry.
        steps = 1
        if _str(seg, "profil", "spline") == "spline":
            steps = int(_num(seg, "profil steps", 1.0))
            if steps == 1:
                step_len = _num(seg, "profil steps length", global_step)
                steps = int(length / step_len) + 1 if step_len else 1
        cur_len = length / steps
        dradius = (radius_end - radius) / steps
        if radius_end != radius and steps != 1:
            dradius = (radius_end - radius) / (steps - 1)
            turned, r = 0.0, radius
            for _ in range(steps):
                turned += cur_len / r
                r += dradius
            cur_len *= arc / turned
        cur_arc = arc / steps
        for k in range(steps):
            if dradius != 0:
                cur_arc = cur_len / radius
            ks = [sw + (ew - sw) * k / steps for sw, ew in sw_ew]
            ke = [sw + (ew - sw) * (k + 1) / steps for sw, ew in sw_ew]
            out.append(
                _Piece(
                    kind, xr, yr, alf, cur_len, radius, cur_arc,
                    (ks[0], ke[0], ks[1], ke[1]), (border[0], border[1]),
                )
            )
            if kind == "str":
                xr += cur_len * math.cos(alf)
                yr += cur_len * math.sin(alf)
            elif kind == "lft":
                inner = radius - wi2
                cx, cy = xl - inner * math.sin(alf), yl + inner * math.cos(alf)
                alf += cur_arc
                xr, yr = cx + (inner + width) * math.sin(alf), cy - (inner + width) * math.cos(alf)
            else:
                inner = radius - wi2
                cx, cy = xr + inner * math.sin(alf), yr - inner * math.cos(alf)
                alf -= cur_arc
                xr, yr = cx - inner * math.sin(alf), cy + inner * math.cos(alf)
            xl, yl = xr - width * math.sin(alf), yr + width * math.cos(alf)
            if kind != "str":
                radius += dradius
    return out, width


def _sample(p: _Piece, width: float, offsets: np.ndarray, n: int) -> np.ndarray:
    """Points at lateral ``offsets`` (m, from the right edge, positive left) of piece ``p``,
    ``n`` samples from its start (inclusive) to its end (exclusive); shape (n, k, 2)."""
    t = np.arange(n) / n
    if p.kind == "str":
        ds = t * p.length
        hx, hy = math.cos(p.alf), math.sin(p.alf)
        nx, ny = -hy, hx  # left normal
        x = p.xr + ds[:, None] * hx + offsets[None, :] * nx
        y = p.yr + ds[:, None] * hy + offsets[None, :] * ny
        return np.stack([x, y], axis=-1)
    inner = p.radius - width / 2.0
    if p.kind == "lft":
        xl, yl = p.xr - width * math.sin(p.alf), p.yr + width * math.cos(p.alf)
        cx, cy = xl - inner * math.sin(p.alf), yl + inner * math.cos(p.alf)
        a = p.alf + t * p.arc
        r = (inner + width) - offsets  # distance from the centre, right edge outermost
        x = cx + r[None, :] * np.sin(a)[:, None]
        y = cy - r[None, :] * np.cos(a)[:, None]
    else:
        cx, cy = p.xr + inner * math.sin(p.alf), p.yr - inner * math.cos(p.alf)
        a = p.alf - t * p.arc
        r = inner + offsets
        x = cx - r[None, :] * np.sin(a)[:, None]
        y = cy + r[None, :] * np.cos(a)[:, None]
    return np.stack([x, y], axis=-1)


def _bbox_min(pieces: list[_Piece], width: float) -> tuple[float, float]:
    """The loader's bounding-box minimum: it starts from the origin and tests the end vertices
    of straights (sides at their end width) and 36 points per curve piece (sides at their
    largest width), for the track edges and the outer edges of borders and sides (a side lies
    outside the border)."""
    xmin = ymin = 0.0
    for p in pieces:
        rs, re_, ls, le = p.side_w
        br, bl = p.border_w
        if p.kind == "str":
            offs = np.array([-(br + re_), 0.0, width, width + bl + le])
            pts = _sample_at(p, width, offs, 1.0)
        else:
            offs = np.array([-(br + max(rs, re_)), 0.0, width, width + bl + max(ls, le)])
            pts = np.concatenate([_sample_at(p, width, offs, (j + 1) / 36.0) for j in range(36)])
        xmin = min(xmin, float(pts[:, 0].min()))
        ymin = min(ymin, float(pts[:, 1].min()))
    return xmin, ymin


def _sample_at(p: _Piece, width: float, offsets: np.ndarray, t: float) -> np.ndarray:
    """Points at lateral ``offsets`` at fraction ``t`` of piece ``p``; shape (k, 2)."""
    if p.kind == "str":
        hx, hy = math.cos(p.alf), math.sin(p.alf)
        d = t * p.length
        return np.stack([p.xr + d * hx - offsets * hy, p.yr + d * hy + offsets * hx], axis=-1)
    inner = p.radius - width / 2.0
    if p.kind == "lft":
        xl, yl = p.xr - width * math.sin(p.alf), p.yr + width * math.cos(p.alf)
        cx, cy = xl - inner * math.sin(p.alf), yl + inner * math.cos(p.alf)
        a = p.alf + t * p.arc
        r = (inner + width) - offsets
        return np.stack([cx + r * math.sin(a), cy - r * math.cos(a)], axis=-1)
    cx, cy = p.xr + inner * math.sin(p.alf), p.yr - inner * math.cos(p.alf)
    a = p.alf - t * p.arc
    r = inner + offsets
    return np.stack([cx - r * math.sin(a), cy + r * math.cos(a)], axis=-1)


# -- public -----------------------------------------------------------------------------------
@functools.lru_cache(maxsize=64)
def _info(path: Path, category: str, name: str) -> TrackInfo:
    root = _load_xml(path)
    title = _str(_section(root, "Header"), "name", name)
    pieces, width = _pieces(root)
    return TrackInfo(category, name, title, sum(p.length for p in pieces), width, path)


def list_tracks(root: Path | None = None) -> list[TrackInfo]:
    """All installed tracks, sorted by category then name. Unparsable tracks are skipped."""
    base = (root or data_dir()) / "tracks"
    out: list[TrackInfo] = []
    if not base.is_dir():
        return out
    for xml in sorted(base.glob("*/*/*.xml")):
        category, name = xml.parent.parent.name, xml.parent.name
        if xml.stem != name:
            continue
        try:
            out.append(_info(xml, category, name))
        except (ET.ParseError, ValueError, OSError):
            continue
    return out


def resolve_track(track: str, root: Path | None = None) -> TrackInfo:
    """Find a track by ``category/name`` (``road/g-track-1``) or by bare name (``g-track-1``).

    Raises:
        ValueError: unknown or ambiguous name; the message lists the installed tracks.
    """
    tracks = list_tracks(root)
    key = track.strip().strip("/")
    if "/" in key:
        found = [t for t in tracks if t.id == key]
    else:
        found = [t for t in tracks if t.name == key]
    if len(found) == 1:
        return found[0]
    names = ", ".join(t.id for t in tracks) or f"none (no tracks under {(root or data_dir())})"
    if not found:
        raise ValueError(f"unknown track {track!r}; installed: {names}")
    raise ValueError(f"ambiguous track {track!r}: {', '.join(t.id for t in found)}")


@functools.lru_cache(maxsize=16)
def _outline(path: Path, spacing: float) -> TrackOutline:
    pieces, width = _pieces(_load_xml(path))
    x0, y0 = _bbox_min(pieces, width)
    offs = np.array([width / 2.0, width, 0.0])  # centre, left, right (from the right edge)
    chunks, s_chunks, s = [], [], 0.0
    for p in pieces:
        n = max(1, math.ceil(p.length / spacing))
        chunks.append(_sample(p, width, offs, n))
        s_chunks.append(s + np.arange(n) / n * p.length)
        s += p.length
    end = _sample_at(pieces[-1], width, offs, 1.0)
    pts = np.concatenate([*chunks, end[None]], axis=0) - np.array([x0, y0])
    s_all = np.concatenate([*s_chunks, [s]])
    for arr in (pts, s_all):
        arr.setflags(write=False)
    return TrackOutline(
        s_all, pts[:, 0].copy(), pts[:, 1].copy(), pts[:, 2].copy(), s, width
    )


def track_outline(track: str | TrackInfo, spacing: float = 2.0) -> TrackOutline:
    """The centre line and both edges of ``track``, sampled every ``spacing`` m or closer.

    Coordinates are TORCS's global frame (the frame of sorlbridge's ``x``/``y``), so a driven
    line can be drawn over the map directly.
    """
    info = track if isinstance(track, TrackInfo) else resolve_track(track)
    if spacing <= 0:
        raise ValueError("spacing must be positive")
    return _outline(info.path, float(spacing))


#: A corner as :func:`corners` gives it: (start m, end m, smallest radius m, "left" | "right").
Corner = tuple[float, float, float, str]


@functools.lru_cache(maxsize=16)
def _corners(path: Path, max_radius: float) -> tuple[Corner, ...]:
    pieces, _ = _pieces(_load_xml(path))
    out: list[Corner] = []
    s = 0.0
    for p in pieces:
        if p.kind in ("lft", "rgt") and 0.0 < p.radius <= max_radius:
            side = "left" if p.kind == "lft" else "right"
            if out and out[-1][3] == side and abs(out[-1][1] - s) < 1e-6:
                start, _end, r, _side = out[-1]
                out[-1] = (start, s + p.length, min(r, p.radius), side)
            else:
                out.append((s, s + p.length, p.radius, side))
        s += p.length
    return tuple(out)


def corners(track: str | TrackInfo, max_radius: float = 150.0) -> list[Corner]:
    """The curves of ``track`` with a centre-line radius of at most ``max_radius`` m, in order
    along the centre line: ``(start_m, end_m, radius_m, "left" | "right")``, distances from the
    start line (TORCS's ``distFromStart``). Adjacent curved segments turning the same way are
    merged into one corner, whose radius is the smallest of its segments (a spiral's radius is
    taken at each of its profile steps); a corner that runs over the start line stays two."""
    info = track if isinstance(track, TrackInfo) else resolve_track(track)
    return list(_corners(info.path, float(max_radius)))
