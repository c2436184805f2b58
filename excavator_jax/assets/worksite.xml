<!--
  The worksite shared by both machines (excavator.xml, excavator_hydraulic.xml): the dump truck, the
  rock and the rover, as mocap bodies placed by the scenario. Included inside their <worldbody>.
-->
<mujoco>
    <!-- Dump truck: chassis with bed (floor at 1.6 m) and a cab at the front (+x). -->
    <body name="truck" mocap="true" pos="7 0 0">
      <geom name="truck_bed" type="box" size="2.0 1.25 0.8" pos="-0.8 0 0.8" rgba="0.3 0.4 0.7 1"/>
      <geom name="truck_cab" type="box" size="0.8 1.25 1.2" pos="2.0 0 1.2" rgba="0.3 0.4 0.7 1"/>
      <site name="dump_area" type="box" size="1.8 1.05 0.85" pos="-0.8 0 3.25" rgba="0 1 0 0.2"/>
    </body>

    <body name="rock" mocap="true" pos="5 4 1">
      <geom name="rock" type="sphere" size="1.0" rgba="0.45 0.4 0.35 1"/>
    </body>

    <body name="rover" mocap="true" pos="-6 -6 1">
      <geom name="rover" type="box" size="1.0 0.75 1.0" rgba="0.8 0.8 0.85 1"/>
    </body>
</mujoco>
