<!--
  Lunar excavator swing scene for excavator_jax.

  The machine is a 20-tonne class hydraulic crawler excavator. Dimensions follow the public
  specification sheet of the Caterpillar 320 (standard "reach" front: 5.7 m boom, 2.9 m stick,
  maximum swing speed 11.3 rpm = 1.18 rad/s, operating weight about 22 t). Link lengths are the
  boom and stick pin-to-pin lengths; the joint ranges are chosen so that the working envelope
  (about 9.5 m reach at ground level, about 8.5 m bucket height) matches the sheet's working-range
  diagram. Cylinder speeds are not on spec sheets: the commanded joint speeds below are ours,
  cautious lunar operating speeds of about half the terrestrial maximum.

  Lunar gravity: 1.62 m/s^2. The solver runs contact-free (contacts and constraints disabled):
  collisions are detected as events from analytic signed distances in excavator_jax/collision.py.
  The arm bodies carry gravcomp="1": hydraulic load-holding valves keep the arm where it is put,
  and the velocity servos only have to track the commanded joint speed.

  Truck, rock and rover are mocap bodies: their poses come from the scenario at reset (and, for
  the rover, from its straight-line motion at every decision), so one compiled model serves every
  scenario. Their geom sizes here are only for viewing; the sizes used for collisions are scenario
  parameters.
-->
<mujoco model="lunar_excavator">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.05" gravity="0 0 -1.62" integrator="implicitfast">
    <flag contact="disable" constraint="disable"/>
  </option>

  <asset>
    <hfield name="terrain" nrow="48" ncol="48" size="12 12 2 0.5"/>
    <texture name="regolith" type="2d" builtin="flat" rgb1="0.55 0.54 0.52" width="64" height="64"/>
    <material name="regolith" texture="regolith" rgba="0.6 0.6 0.58 1"/>
  </asset>

  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <joint damping="0" armature="1000"/>
  </default>

  <worldbody>
    <light pos="0 0 30" dir="0 0 -1" directional="true"/>
    <camera name="overhead" pos="0 0 32" xyaxes="1 0 0 0 1 0"/>
    <!-- Heights in metres are geom z + hfield value * 2: the terrain spans -1 m .. +1 m. -->
    <geom name="terrain" type="hfield" hfield="terrain" pos="0 0 -1" material="regolith"/>

    <!-- Undercarriage (fixed): tracks and car body. The "tracks" and "cab_body" boxes are the
         machine's own body for self-collision (collision.body_clearance); their sizes are close
         to the Cat 320 sheet's track length (about 4.5 m), undercarriage width (about 3 m) and
         tail-swing radius (about 2.8 m). -->
    <body name="undercarriage" pos="0 0 0">
      <geom name="tracks" type="box" size="2.3 1.6 0.5" pos="0 0 0.5" rgba="0.2 0.2 0.2 1"/>
      <!-- Upper structure: the cab swings about the vertical axis. -->
      <body name="cab" pos="0 0 1.0" gravcomp="1">
        <joint name="swing" type="hinge" axis="0 0 1" range="-3.0 3.0"/>
        <inertial pos="-0.8 0 0.6" mass="12000" diaginertia="18000 30000 35000"/>
        <geom name="cab_body" type="box" size="1.6 1.4 0.6" pos="-0.8 0 0.6" rgba="0.9 0.7 0.1 1"/>
        <!-- Boom: pivot 0.6 m ahead of the swing axis, 2.0 m above ground. -->
        <body name="boom" pos="0.6 0 1.0" gravcomp="1">
          <joint name="boom" type="hinge" axis="0 -1 0" range="-0.55 1.05"/>
          <inertial pos="2.85 0 0" mass="2000" diaginertia="200 5500 5500"/>
          <geom name="boom" type="capsule" fromto="0 0 0 5.7 0 0" size="0.35" rgba="0.9 0.7 0.1 1"/>
          <site name="boom_base" pos="0 0 0"/>
          <!-- Stick: angle relative to the boom, negative folds it under. -->
          <body name="stick" pos="5.7 0 0" gravcomp="1">
            <joint name="stick" type="hinge" axis="0 -1 0" range="-2.5 -0.45"/>
            <inertial pos="1.45 0 0" mass="1000" diaginertia="80 800 800"/>
            <geom name="stick" type="capsule" fromto="0 0 0 2.9 0 0" size="0.25" rgba="0.9 0.7 0.1 1"/>
            <site name="stick_base" pos="0 0 0"/>
            <site name="stick_tip" pos="2.9 0 0"/>
            <!-- Bucket at a fixed loaded curl, 0.7 m from the stick tip; its centre is the
                 reference point for distances and for the dump area. Mass includes the load. -->
            <body name="bucket" pos="2.9 0 0" gravcomp="1">
              <inertial pos="0.35 0 -0.6" mass="1800" diaginertia="300 300 300"/>
              <geom name="bucket" type="sphere" pos="0.35 0 -0.6" size="0.6" rgba="0.5 0.5 0.5 1"/>
              <site name="bucket" pos="0.35 0 -0.6"/>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Truck, rock and rover: the worksite, shared with excavator_hydraulic.xml. -->
    <include file="worksite.xml"/>
  </worldbody>

  <actuator>
    <velocity name="swing" joint="swing" kv="2e7" ctrlrange="-0.6 0.6"/>
    <velocity name="boom" joint="boom" kv="6e6" ctrlrange="-0.3 0.3"/>
    <velocity name="stick" joint="stick" kv="1.5e6" ctrlrange="-0.4 0.4"/>
  </actuator>
</mujoco>
