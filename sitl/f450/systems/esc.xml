<?xml version="1.0"?>
<!--
  ESCs of the lawn-hil F450: first-order lag of the ESC command (fcs/throttle-cmd-norm[i], 0..1), then the
  PWM duty is scaled by the battery voltage relative to the motor model's maxvolts (the flight model sets
  systems/battery/voltage-ratio from its LiPo model), giving the motor terminal voltage fraction
  fcs/throttle-pos-norm[i].
-->
<system name="esc">
  <property value="1.0">systems/battery/voltage-ratio</property>
  <channel name="ESC">
    <lag_filter name="systems/esc/duty[0]">
      <input>fcs/throttle-cmd-norm[0]</input>
      <c1>25.0</c1>
      <clipto> <min>0.0</min> <max>1.0</max> </clipto>
    </lag_filter>
    <lag_filter name="systems/esc/duty[1]">
      <input>fcs/throttle-cmd-norm[1]</input>
      <c1>25.0</c1>
      <clipto> <min>0.0</min> <max>1.0</max> </clipto>
    </lag_filter>
    <lag_filter name="systems/esc/duty[2]">
      <input>fcs/throttle-cmd-norm[2]</input>
      <c1>25.0</c1>
      <clipto> <min>0.0</min> <max>1.0</max> </clipto>
    </lag_filter>
    <lag_filter name="systems/esc/duty[3]">
      <input>fcs/throttle-cmd-norm[3]</input>
      <c1>25.0</c1>
      <clipto> <min>0.0</min> <max>1.0</max> </clipto>
    </lag_filter>
    <fcs_function name="systems/esc/volts-norm[0]">
      <function><product><property>systems/esc/duty[0]</property><property>systems/battery/voltage-ratio</property></product></function>
      <output>fcs/throttle-pos-norm[0]</output>
    </fcs_function>
    <fcs_function name="systems/esc/volts-norm[1]">
      <function><product><property>systems/esc/duty[1]</property><property>systems/battery/voltage-ratio</property></product></function>
      <output>fcs/throttle-pos-norm[1]</output>
    </fcs_function>
    <fcs_function name="systems/esc/volts-norm[2]">
      <function><product><property>systems/esc/duty[2]</property><property>systems/battery/voltage-ratio</property></product></function>
      <output>fcs/throttle-pos-norm[2]</output>
    </fcs_function>
    <fcs_function name="systems/esc/volts-norm[3]">
      <function><product><property>systems/esc/duty[3]</property><property>systems/battery/voltage-ratio</property></product></function>
      <output>fcs/throttle-pos-norm[3]</output>
    </fcs_function>
  </channel>
</system>
