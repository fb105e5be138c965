<?xml version="1.0"?>
<!--
  hoid_ce: the seed paper's controlled element Kc / (s^2 + wc s) as a JSBSim model.

  The pitch attitude hoid/ce/theta-deg [deg] responds to the stick hoid/ce/u [-] as
  Kc / (s^2 + wc s), with Kc = hoid/ce/Kc and wc = hoid/ce/wc [rad/s] set every step by the
  scenario (the sigmoid of Eq. 2). JSBSim's stock integrators are trapezoidal (a half-step input
  delay), so the state is stepped exactly (zero-order hold, u, Kc, wc held over the step h) by
  fcs_function components that keep it in properties:

      x = wc h,  E = exp(-x),  g1 = (1 - E) / wc,  g2 = (h - g1) / wc   (series for x < 1e-3)
      theta[k+1] = theta[k] + g1 q[k] + Kc g2 u[k]
      q[k+1]     = E q[k] + Kc g1 u[k]

  the same formulas as hoid_fsim.plant.native. The rigid body is held (forces/hold-down = 1):
  this model is the controlled element of a compensatory tracking task, not a flying airframe.
-->
<fdm_config name="hoid_ce" version="2.0" release="PRODUCTION">
  <fileheader>
    <author>hoid-fsim</author>
    <description>Controlled element Kc/(s^2 + wc s) with exact zero-order-hold stepping</description>
  </fileheader>

  <metrics>
    <wingarea unit="FT2"> 1 </wingarea>
    <wingspan unit="FT"> 1 </wingspan>
    <chord unit="FT"> 1 </chord>
    <htailarea unit="FT2"> 0 </htailarea>
    <htailarm unit="FT"> 0 </htailarm>
    <vtailarea unit="FT2"> 0 </vtailarea>
    <vtailarm unit="FT"> 0 </vtailarm>
    <location name="AERORP" unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="VRP" unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <ixx unit="SLUG*FT2"> 100 </ixx>
    <iyy unit="SLUG*FT2"> 100 </iyy>
    <izz unit="SLUG*FT2"> 100 </izz>
    <emptywt unit="LBS"> 1000 </emptywt>
    <location name="CG" unit="IN"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </mass_balance>

  <ground_reactions/>
  <propulsion/>

  <system name="hoid-ce">
    <property value="0.0">hoid/ce/u</property>
    <property value="90.0">hoid/ce/Kc</property>
    <property value="6.0">hoid/ce/wc</property>
    <property value="0.01">hoid/ce/h</property>
    <property value="0.0">hoid/ce/theta-deg</property>
    <property value="0.0">hoid/ce/q-degps</property>

    <channel name="exact-zoh-step">
      <fcs_function name="hoid/ce/x">
        <function>
          <product> <property>hoid/ce/wc</property> <property>hoid/ce/h</property> </product>
        </function>
      </fcs_function>
      <fcs_function name="hoid/ce/E">
        <function>
          <exp> <product> <value>-1.0</value> <property>hoid/ce/x</property> </product> </exp>
        </function>
      </fcs_function>
      <fcs_function name="hoid/ce/g1">
        <function>
          <ifthen>
            <lt> <property>hoid/ce/x</property> <value>0.001</value> </lt>
            <!-- h (1 - x/2 + x^2/6 - x^3/24) -->
            <product>
              <property>hoid/ce/h</property>
              <sum>
                <value>1.0</value>
                <product> <value>-0.5</value> <property>hoid/ce/x</property> </product>
                <quotient> <pow> <property>hoid/ce/x</property> <value>2</value> </pow> <value>6.0</value> </quotient>
                <quotient> <pow> <property>hoid/ce/x</property> <value>3</value> </pow> <value>-24.0</value> </quotient>
              </sum>
            </product>
            <quotient>
              <difference> <value>1.0</value> <property>hoid/ce/E</property> </difference>
              <property>hoid/ce/wc</property>
            </quotient>
          </ifthen>
        </function>
      </fcs_function>
      <fcs_function name="hoid/ce/g2">
        <function>
          <ifthen>
            <lt> <property>hoid/ce/x</property> <value>0.001</value> </lt>
            <!-- h^2 (1/2 - x/6 + x^2/24 - x^3/120) -->
            <product>
              <property>hoid/ce/h</property>
              <property>hoid/ce/h</property>
              <sum>
                <value>0.5</value>
                <quotient> <property>hoid/ce/x</property> <value>-6.0</value> </quotient>
                <quotient> <pow> <property>hoid/ce/x</property> <value>2</value> </pow> <value>24.0</value> </quotient>
                <quotient> <pow> <property>hoid/ce/x</property> <value>3</value> </pow> <value>-120.0</value> </quotient>
              </sum>
            </product>
            <quotient>
              <difference> <property>hoid/ce/h</property> <property>hoid/ce/g1</property> </difference>
              <property>hoid/ce/wc</property>
            </quotient>
          </ifthen>
        </function>
      </fcs_function>
      <!-- both next values from the old state, then assign -->
      <fcs_function name="hoid/ce/theta-next">
        <function>
          <sum>
            <sum>
              <property>hoid/ce/theta-deg</property>
              <product> <property>hoid/ce/g1</property> <property>hoid/ce/q-degps</property> </product>
            </sum>
            <product>
              <product> <property>hoid/ce/Kc</property> <property>hoid/ce/g2</property> </product>
              <property>hoid/ce/u</property>
            </product>
          </sum>
        </function>
      </fcs_function>
      <fcs_function name="hoid/ce/q-next">
        <function>
          <sum>
            <product> <property>hoid/ce/E</property> <property>hoid/ce/q-degps</property> </product>
            <product>
              <product> <property>hoid/ce/Kc</property> <property>hoid/ce/g1</property> </product>
              <property>hoid/ce/u</property>
            </product>
          </sum>
        </function>
      </fcs_function>
      <pure_gain name="hoid/ce/theta-assign">
        <input>hoid/ce/theta-next</input>
        <gain>1.0</gain>
        <output>hoid/ce/theta-deg</output>
      </pure_gain>
      <pure_gain name="hoid/ce/q-assign">
        <input>hoid/ce/q-next</input>
        <gain>1.0</gain>
        <output>hoid/ce/q-degps</output>
      </pure_gain>
    </channel>
  </system>

  <aerodynamics>
    <axis name="DRAG"/> <axis name="SIDE"/> <axis name="LIFT"/>
    <axis name="ROLL"/> <axis name="PITCH"/> <axis name="YAW"/>
  </aerodynamics>
</fdm_config>
