<?xml version="1.0" encoding="UTF-8"?>
<!-- sorlbridge robot description: one driver, index 0, driven by an SCR client over UDP.
     Installed by scripts/install-torcs.sh as $SORL_TORCS_HOME/local/drivers/sorlbridge/sorlbridge.xml -->
<!DOCTYPE params SYSTEM "../../libs/tgf/params.dtd">
<params name="sorlbridge" type="robotdef">
  <section name="Robots">
    <section name="index">
      <section name="0">
        <attstr name="name" val="sorlbridge 0"/>
        <attstr name="desc" val="SCR protocol bridge for sorl"/>
        <attstr name="team" val="sorl"/>
        <attstr name="author" val="sorl"/>
        <attstr name="car name" val="car1-trb1"/>
        <attnum name="race number" val="1"/>
        <attnum name="red" val="0.2"/>
        <attnum name="green" val="0.6"/>
        <attnum name="blue" val="1.0"/>
      </section>
    </section>
  </section>
</params>
