<?xml version="1.0"?>
<!--
  hoid_pitch_task: the pitch-attitude tracking task's flight control on a stock JSBSim aircraft.

  hoid-fsim flies a derived copy of the aircraft (hoid_fsim.plant.airframe.derived_aircraft):
  the stock file with this system listed before its <flight_control>, so that this channel runs
  first in each frame and its output feeds the aircraft's own pitch and roll channels.

  - The pilot's stick hoid/fcs/stick-norm (+: nose up) commands the elevator through
    hoid/fcs/stick-gain and hoid/fcs/elevator-effectiveness (a damage event scales it).
  - A stability augmentation, engaged by hoid/fcs/sas-engaged (0 / 1): pitch damper and attitude
    stiffness, sas = kq q [rad/s] + ktheta (theta - theta_trim) [deg]. The SAS-off event of a
    scenario sets hoid/fcs/sas-engaged to 0, a failure to direct law.
  - fcs/elevator-cmd-norm = clip(-stick_gain eff stick + sas, -1, 1) (+: nose down).
  - A wings leveller, engaged by hoid/fcs/leveller-engaged, so that the lateral axis does not
    wander off: clip(-(kphi phi [deg] + kp p [rad/s]), -1, 1) on fcs/roll-trim-cmd-norm, which
    the aircraft's roll channel adds to fcs/aileron-cmd-norm (where the trim left the aileron
    that holds the propeller's torque; the trim adjusts that property, so nothing here may
    write it).

  The trim is made with both disengaged (the stick at 0), then theta_trim is set and they engage.
  JSBSim propagates the state first in each frame and then runs the flight control, so these laws
  act on the attitude and rates of the frame itself (no sample of delay).
-->
<system name="hoid pitch-attitude task">
  <property value="0">hoid/fcs/stick-norm</property>
  <property value="0.35">hoid/fcs/stick-gain</property>
  <property value="1">hoid/fcs/elevator-effectiveness</property>
  <property value="0">hoid/fcs/sas-engaged</property>
  <property value="0">hoid/fcs/sas-kq</property>
  <property value="0">hoid/fcs/sas-ktheta</property>
  <property value="0">hoid/fcs/theta-trim-deg</property>
  <property value="0">hoid/fcs/leveller-engaged</property>
  <property value="0.03">hoid/fcs/leveller-kphi</property>
  <property value="0.3">hoid/fcs/leveller-kp</property>

  <channel name="hoid pitch">
    <fcs_function name="hoid/fcs/stick-elevator-norm">
      <function>
        <product>
          <value>-1</value>
          <property>hoid/fcs/stick-gain</property>
          <property>hoid/fcs/elevator-effectiveness</property>
          <property>hoid/fcs/stick-norm</property>
        </product>
      </function>
    </fcs_function>
    <fcs_function name="hoid/fcs/sas-norm">
      <function>
        <product>
          <property>hoid/fcs/sas-engaged</property>
          <sum>
            <product>
              <property>hoid/fcs/sas-kq</property>
              <property>velocities/q-rad_sec</property>
            </product>
            <product>
              <property>hoid/fcs/sas-ktheta</property>
              <difference>
                <property>attitude/theta-deg</property>
                <property>hoid/fcs/theta-trim-deg</property>
              </difference>
            </product>
          </sum>
        </product>
      </function>
    </fcs_function>
    <summer name="hoid/fcs/elevator-sum">
      <input>hoid/fcs/stick-elevator-norm</input>
      <input>hoid/fcs/sas-norm</input>
      <clipto>
        <min>-1</min>
        <max>1</max>
      </clipto>
      <output>fcs/elevator-cmd-norm</output>
    </summer>
  </channel>

  <channel name="hoid wings leveller">
    <fcs_function name="hoid/fcs/leveller-norm">
      <function>
        <product>
          <value>-1</value>
          <property>hoid/fcs/leveller-engaged</property>
          <sum>
            <product>
              <property>hoid/fcs/leveller-kphi</property>
              <property>attitude/phi-deg</property>
            </product>
            <product>
              <property>hoid/fcs/leveller-kp</property>
              <property>velocities/p-rad_sec</property>
            </product>
          </sum>
        </product>
      </function>
      <clipto>
        <min>-1</min>
        <max>1</max>
      </clipto>
      <output>fcs/roll-trim-cmd-norm</output>
    </fcs_function>
  </channel>
</system>
