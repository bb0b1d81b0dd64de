<?xml version="1.0"?>
<!--
  flypend MAVLink dialect: common.xml plus one message for the pendulum marker.

  Message id 48100 (PENDULUM_MARKER) lies outside every range allocated in
  pymavlink 2.4.50's all.xml (common 0-299/300-10000, ASLUAV 8000-8999,
  uAvionix 10001-10999, ardupilotmega 11000-11999, icarous 42000-42999,
  cubepilot 50000-50099, csAirLink 52000-52099, storm32 60000-60049,
  AVSSUAS 60050-60099) and is used by no shipped XML (tests/link/test_link_dialect.py
  checks this). It needs MAVLink 2 framing (ids above 255).

  The Python module is generated from this file by pymavlink's mavgen on first
  import (flypend.link.dialect); never edit generated code.
-->
<mavlink>
  <include>common.xml</include>
  <dialect>0</dialect>
  <messages>
    <message id="48100" name="PENDULUM_MARKER">
      <description>Position of the motion-capture marker at the top of the balanced pendulum (Hehn and D'Andrea, ICRA 2011, Sec. VI), in the same local NED frame and time base as ATT_POS_MOCAP.</description>
      <field type="uint64_t" name="time_usec" units="us">Capture timestamp, same time base as ATT_POS_MOCAP.time_usec.</field>
      <field type="float" name="x" units="m">Marker X position (NED, north).</field>
      <field type="float" name="y" units="m">Marker Y position (NED, east).</field>
      <field type="float" name="z" units="m">Marker Z position (NED, down).</field>
      <field type="uint8_t" name="quality">Tracking quality: 0 = marker not tracked (position invalid), 1..255 = tracked, higher is better.</field>
    </message>
  </messages>
</mavlink>
