<?xml version="1.0"?>
<!--
  lawn-hil F450 sensing quadcopter (X frame, 450 mm motor-to-motor diagonal).

  All-up mass 1.72 kg: frame, motors, ESCs, props, Pixhawk 2.4.8 and M8N GNSS (0.93 kg), a 4S 5000 mAh
  LiPo (0.45 kg), the paper's payload (Sec. VI-A): Jetson Orin NX on its carrier (0.17 kg), ADALM-Pluto Rev C
  (0.11 kg) and two dipole antennas on the landing legs, about 30 cm apart (0.03 kg each).

  Structural frame (JSBSim): x aft, y right, z up, metres.  Motors in ArduPilot's quad-X order:
  engine 0 = motor 1 front-right (CCW), 1 = motor 2 back-left (CCW), 2 = motor 3 front-left (CW),
  3 = motor 4 back-right (CW).  Inputs: fcs/throttle-cmd-norm[i] (ESC command, 0..1), through the ESC lag
  and the battery-voltage ratio in systems/esc.xml.
-->
<fdm_config name="f450" version="2.0" release="BETA">
  <fileheader>
    <author>lawn-hil</author>
    <description>F450 quadcopter with sensing payload for the lawn-hil SITL</description>
  </fileheader>

  <metrics>
    <!-- reference area for body drag: frontal area of frame, payload and legs -->
    <wingarea unit="M2">0.060</wingarea>
    <wingspan unit="M">0.450</wingspan>
    <chord unit="M">0.200</chord>
    <location name="AERORP" unit="M"> <x>0.0</x> <y>0.0</y> <z>0.0</z> </location>
    <location name="EYEPOINT" unit="M"> <x>0.0</x> <y>0.0</y> <z>0.0</z> </location>
    <location name="VRP" unit="M"> <x>0.0</x> <y>0.0</y> <z>0.0</z> </location>
  </metrics>

  <mass_balance>
    <!-- frame + 4 motors + 4 ESCs + props + flight controller + GNSS mast -->
    <ixx unit="KG*M2">0.0125</ixx>
    <iyy unit="KG*M2">0.0125</iyy>
    <izz unit="KG*M2">0.0225</izz>
    <emptywt unit="KG">0.93</emptywt>
    <location name="CG" unit="M"> <x>0.0</x> <y>0.0</y> <z>0.0</z> </location>
    <pointmass name="LiPo 4S 5000 mAh">
      <weight unit="KG">0.45</weight>
      <location unit="M"> <x>0.0</x> <y>0.0</y> <z>-0.045</z> </location>
    </pointmass>
    <pointmass name="Jetson Orin NX with carrier">
      <weight unit="KG">0.17</weight>
      <location unit="M"> <x>-0.02</x> <y>0.0</y> <z>0.055</z> </location>
    </pointmass>
    <pointmass name="ADALM-Pluto Rev C">
      <weight unit="KG">0.11</weight>
      <location unit="M"> <x>0.031</x> <y>0.0</y> <z>-0.030</z> </location>
    </pointmass>
    <pointmass name="antenna left leg">
      <weight unit="KG">0.03</weight>
      <location unit="M"> <x>0.0</x> <y>-0.15</y> <z>-0.12</z> </location>
    </pointmass>
    <pointmass name="antenna right leg">
      <weight unit="KG">0.03</weight>
      <location unit="M"> <x>0.0</x> <y>0.15</y> <z>-0.12</z> </location>
    </pointmass>
  </mass_balance>

  <ground_reactions>
    <!-- the four feet of the landing legs (antennas on them ~30 cm apart, Sec. II), 0.19 m below the CG;
         friction of grass -->
    <contact type="STRUCTURE" name="foot front right">
      <location unit="M"> <x>-0.15</x> <y>0.15</y> <z>-0.19</z> </location>
      <static_friction>0.6</static_friction>
      <dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">2500</spring_coeff>
      <damping_coeff unit="N/M/SEC">90</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot back left">
      <location unit="M"> <x>0.15</x> <y>-0.15</y> <z>-0.19</z> </location>
      <static_friction>0.6</static_friction>
      <dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">2500</spring_coeff>
      <damping_coeff unit="N/M/SEC">90</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot front left">
      <location unit="M"> <x>-0.15</x> <y>-0.15</y> <z>-0.19</z> </location>
      <static_friction>0.6</static_friction>
      <dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">2500</spring_coeff>
      <damping_coeff unit="N/M/SEC">90</damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot back right">
      <location unit="M"> <x>0.15</x> <y>0.15</y> <z>-0.19</z> </location>
      <static_friction>0.6</static_friction>
      <dynamic_friction>0.5</dynamic_friction>
      <spring_coeff unit="N/M">2500</spring_coeff>
      <damping_coeff unit="N/M/SEC">90</damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <!-- motors at 45 deg on a 0.225 m arm; thrust axis pitched up to body -z; sense +1 spins CCW seen from above -->
    <engine file="f450_motor" name="motor 1 front right">
      <thruster file="f450_prop">
        <location unit="M"> <x>-0.159</x> <y>0.159</y> <z>0.03</z> </location>
        <orient unit="DEG"> <roll>0</roll> <pitch>90</pitch> <yaw>0</yaw> </orient>
        <sense>1</sense>
      </thruster>
    </engine>
    <engine file="f450_motor" name="motor 2 back left">
      <thruster file="f450_prop">
        <location unit="M"> <x>0.159</x> <y>-0.159</y> <z>0.03</z> </location>
        <orient unit="DEG"> <roll>0</roll> <pitch>90</pitch> <yaw>0</yaw> </orient>
        <sense>1</sense>
      </thruster>
    </engine>
    <engine file="f450_motor" name="motor 3 front left">
      <thruster file="f450_prop">
        <location unit="M"> <x>-0.159</x> <y>-0.159</y> <z>0.03</z> </location>
        <orient unit="DEG"> <roll>0</roll> <pitch>90</pitch> <yaw>0</yaw> </orient>
        <sense>-1</sense>
      </thruster>
    </engine>
    <engine file="f450_motor" name="motor 4 back right">
      <thruster file="f450_prop">
        <location unit="M"> <x>0.159</x> <y>0.159</y> <z>0.03</z> </location>
        <orient unit="DEG"> <roll>0</roll> <pitch>90</pitch> <yaw>0</yaw> </orient>
        <sense>-1</sense>
      </thruster>
    </engine>
  </propulsion>

  <system file="esc"/>

  <aerodynamics>
    <!-- body drag along the relative wind: bluff body, more area seen from above than from the side -->
    <axis name="DRAG">
      <function name="aero/force/body_drag">
        <description>Body drag: qbar * S * CD(alpha), CD from 1.0 (side) to 1.6 (vertical flow)</description>
        <product>
          <property>aero/qbar-area</property>
          <sum>
            <value>1.0</value>
            <product>
              <value>0.6</value>
              <sin><property>aero/alpha-rad</property></sin>
              <sin><property>aero/alpha-rad</property></sin>
            </product>
          </sum>
        </product>
      </function>
    </axis>
    <!-- rotational damping of the frame and rotor discs (small; keeps the moment axes explicit) -->
    <axis name="ROLL">
      <function name="aero/moment/roll_damping">
        <description>Roll damping moment, ft*lbf: -0.0005 * p</description>
        <product><value>-0.0005</value><property>velocities/p-aero-rad_sec</property></product>
      </function>
    </axis>
    <axis name="PITCH">
      <function name="aero/moment/pitch_damping">
        <description>Pitch damping moment, ft*lbf: -0.0005 * q</description>
        <product><value>-0.0005</value><property>velocities/q-aero-rad_sec</property></product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/moment/yaw_damping">
        <description>Yaw damping moment, ft*lbf: -0.0010 * r</description>
        <product><value>-0.0010</value><property>velocities/r-aero-rad_sec</property></product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
