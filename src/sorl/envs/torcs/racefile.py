"""The race manager file ``torcs-bin -r`` runs: one driver, sorl's robot."""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from sorl.envs.torcs.install import ROBOT
from sorl.envs.torcs.tracks import TrackInfo

__all__ = ["race_xml"]


def race_xml(
    track: TrackInfo,
    *,
    laps: int = 1000,
    fuel: bool = False,
    damage: bool = False,
    start_m: float = 25.0,
    module: str = ROBOT,
    idx: int = 0,
    display_mode: str = "results only",
    priority: int = 10,
) -> str:
    """A one-driver race manager file: for ``torcs-bin -r`` (results-only display), or with
    ``display_mode="normal"`` a race shown in a window.

    ``laps`` is large so that the race ends only when sorl ends it; ``fuel``/``damage`` False set
    the consumption and damage factors to 0 (no empty tank, no damage limit). ``start_m`` is the
    starting grid's "distance to start": how far before the start line the car stands (sorl's
    25 m; the lineage's practice race, 100 m). ``priority``
    orders the race among TORCS's race types in its menu (the lowest first).
    """
    q = quoteattr
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="sorl" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="sorl"/>
    <attstr name="description" val="sorl lane keeping"/>
    <attnum name="priority" val="{int(priority)}"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val={q(track.name)}/>
      <attstr name="category" val={q(track.category)}/>
    </section>
  </section>
  <section name="Races">
    <section name="1">
      <attstr name="name" val="Race"/>
    </section>
  </section>
  <section name="Race">
    <attnum name="laps" val="{int(laps)}"/>
    <attnum name="distance" val="0"/>
    <attstr name="type" val="race"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="no"/>
    <attstr name="display mode" val={q(display_mode)}/>
    <attstr name="display results" val="no"/>
    <attnum name="fuel consumption factor" val="{1.0 if fuel else 0.0}"/>
    <attnum name="damage factor" val="{1.0 if damage else 0.0}"/>
    <attnum name="tire factor" val="0"/>
    <section name="Starting Grid">
      <attnum name="rows" val="1"/>
      <attnum name="distance to start" val="{float(start_m):g}"/>
      <attnum name="distance between columns" val="20"/>
      <attnum name="offset within a column" val="10"/>
      <attnum name="initial speed" val="0"/>
      <attnum name="initial height" val="0.2"/>
    </section>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="1"/>
    <attnum name="focused idx" val="{int(idx)}"/>
    <attstr name="focused module" val={q(module)}/>
    <section name="1">
      <attnum name="idx" val="{int(idx)}"/>
      <attstr name="module" val={q(module)}/>
    </section>
  </section>
</params>
"""
