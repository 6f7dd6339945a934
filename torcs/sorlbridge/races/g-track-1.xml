<?xml version="1.0" encoding="UTF-8"?>
<!-- sorl: one sorlbridge car on road/g-track-1, unlimited driving (laps 10000), no fuel use, no
     damage. Run with torcs-bin -r (see torcs/sorlbridge/README.md). -->
<!DOCTYPE params SYSTEM "params.dtd">
<params name="sorl" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="sorl"/>
    <attstr name="description" val="sorl episode"/>
    <attnum name="priority" val="10"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val="g-track-1"/>
      <attstr name="category" val="road"/>
    </section>
  </section>
  <section name="Races">
    <section name="1">
      <attstr name="name" val="Race"/>
    </section>
  </section>
  <section name="Race">
    <attstr name="type" val="race"/>
    <attnum name="laps" val="10000"/>
    <attnum name="distance" val="0"/>
    <attnum name="fuel consumption factor" val="0"/>
    <attnum name="damage factor" val="0"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="no"/>
    <section name="Starting Grid">
      <attnum name="rows" val="1"/>
      <attnum name="distance to start" val="25"/>
      <attnum name="distance between columns" val="20"/>
      <attnum name="offset within a column" val="10"/>
      <attnum name="initial speed" val="0"/>
      <attnum name="initial height" val="0.2"/>
    </section>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="1"/>
    <attnum name="focused idx" val="0"/>
    <attstr name="focused module" val="sorlbridge"/>
    <section name="1">
      <attnum name="idx" val="0"/>
      <attstr name="module" val="sorlbridge"/>
    </section>
  </section>
</params>
