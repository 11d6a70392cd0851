<?xml version="1.0"?>
<!-- 2312-class 800 Kv outrunner (E305-like) on a 4S pack; maxvolts is the full-charge pack voltage. -->
<brushless_dc_motor name="f450 2312 800Kv">
  <velocityconstant>800</velocityconstant>
  <coilresistance>0.110</coilresistance>
  <noloadcurrent>0.40</noloadcurrent>
  <maxvolts>16.8</maxvolts>
  <deceleration_factor>0.3</deceleration_factor>
</brushless_dc_motor>
