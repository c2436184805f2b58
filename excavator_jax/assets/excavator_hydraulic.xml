<!--
  Lunar excavator swing scene for excavator_jax: the hydraulic machine (EnvConfig(dynamics="hydraulic")).

  The same machine, worksite and dimensions as excavator.xml (the Caterpillar 320's specification
  sheet: 5.7 m boom, 2.9 m stick, joint ranges for its working envelope). What differs is that the
  arm has dynamics:

  * Gravity acts on the arm (no gravcomp). Lunar gravity, 1.62 m/s^2.
  * Masses of a 20-tonne class machine. The Cat 320 weighs about 22 t in operation; the sheet gives
    no part masses, so these are the library's estimates for a machine of that weight: upper
    structure with counterweight 12 t (its centre of mass behind the swing axis, as the
    counterweight puts it), boom 2 t, stick 1 t, an empty 1 m^3 general-duty bucket 0.9 t
    (Caterpillar's 1.0-1.2 m^3 buckets for the 320 weigh 0.8-1.0 t), and the undercarriage the
    rest of the operating weight, 6.1 t (it does not move: it enters only the tipping margin). MuJoCo then gives the upper
    structure 81,000-366,000 kg m^2 about the swing axis, with the arm folded or stretched and
    the bucket empty or full.
  * The payload is a body of its own ("payload", in the bucket) whose mass each episode sets from
    its scenario's payload_kg (the environment writes it into the batched MJX model; the default
    here is the middle of the documented range, 1,250 kg). Its inertia is that of a uniform ball
    of 0.6 m radius, the bucket sphere's: 0.144 kg m^2 per kg.
  * Each joint is driven as a valve-controlled hydraulic drive (excavator_jax/sim/hydraulics.py):
    - flow limit: the joint speed the drive can reach, the same cautious lunar speeds as the
      servo machine (about half the terrestrial maximum; the Cat 320's swing reaches 11.3 rpm =
      1.18 rad/s): the custom numeric "flow_limit", rad/s;
    - valve lag: the commanded speed passes a first-order filter of time constant 0.1 s, the
      library's choice within the 0.05-0.15 s reported for the main spools of excavator control
      valves (Mattila et al., "A survey on control of hydraulic robotic manipulators with
      projection to future trends", IEEE/ASME Trans. Mechatronics 22(2), 2017): each actuator's
      dynprm[0], s (its dyntype is none: MuJoCo does not read it, the drive law does);
    - the drives exert the torques that bring the joints to the valves' speeds within one
      physics step (the arm's equations of motion: MuJoCo's mass matrix and bias forces); a drive
      whose torque would pass its pressure limit exerts the limit while the others still reach
      their speeds; a joint at its end stop, commanded into it, rests on the stop, which takes
      its load. The actuators apply the drives' torques; their forcerange is the pressure limit;
    - pressure limit: swing 74 kN m, the Cat 320's published maximum swing torque. Boom 550 kN m:
      two 120 mm bore cylinders at the 35 MPa relief pressure (791 kN) on a lever arm of 0.7 m,
      the library's estimate. Stick 270 kN m: one 140 mm cylinder at 35 MPa (539 kN) on 0.5 m,
      the library's estimate. Bores and relief pressure are those of 20-tonne class machines
      (Cat 320 sheet: main system relief 35 MPa);
    - load holding at no-op: the valves' speeds are zero, so the drives hold the arm against
      gravity (the holding torques are the gravity torques, within the pressure limits), as
      load-holding valves do.
    A stiff velocity actuator (MuJoCo's kv) would do the same, but MJX's implicit integrator
    differentiates an actuator's velocity gain whether or not its force is clipped, which
    freezes a saturated drive; MuJoCo's C engine does not, so the two would disagree.
  * Joint armature 0 and no damping: the inertia is the links' own.
  * The support is the tracks' footprint (the "tracks" box, 4.6 m x 3.2 m, as excavator.xml): the
    environment records each episode's tipping margin, the moment about the footprint's edges
    that the ground's reaction (the weight and inertial reactions of the arm, the load and the
    rest) needs there, per the machine's weight.

  The solver runs contact-free (contacts and constraints disabled), as the servo machine does:
  collisions are events of analytic signed distances (excavator_jax/sim/collision.py), and the
  hydraulic end stops are the environment's clip of the joint angles.
-->
<mujoco model="lunar_excavator_hydraulic">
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
    <joint damping="0" armature="0"/>
  </default>

  <worldbody>
    <light pos="0 0 30" dir="0 0 -1" directional="true"/>
    <camera name="overhead" pos="0 0 32" xyaxes="1 0 0 0 1 0"/>
    <geom name="terrain" type="hfield" hfield="terrain" pos="0 0 -1" material="regolith"/>

    <!-- Geometry as in excavator.xml (its comments give the sources). -->
    <body name="undercarriage" pos="0 0 0">
      <inertial pos="0 0 0.5" mass="6100" diaginertia="5700 11300 16000"/>
      <geom name="tracks" type="box" size="2.3 1.6 0.5" pos="0 0 0.5" rgba="0.2 0.2 0.2 1"/>
      <body name="cab" pos="0 0 1.0">
        <joint name="swing" type="hinge" axis="0 0 1" range="-3.0 3.0"/>
        <inertial pos="-0.8 0 0.6" mass="12000" diaginertia="18000 30000 35000"/>
        <geom name="cab_body" type="box" size="1.6 1.4 0.6" pos="-0.8 0 0.6" rgba="0.9 0.7 0.1 1"/>
        <body name="boom" pos="0.6 0 1.0">
          <joint name="boom" type="hinge" axis="0 -1 0" range="-0.55 1.05"/>
          <inertial pos="2.85 0 0" mass="2000" diaginertia="200 5500 5500"/>
          <geom name="boom" type="capsule" fromto="0 0 0 5.7 0 0" size="0.35" rgba="0.9 0.7 0.1 1"/>
          <site name="boom_base" pos="0 0 0"/>
          <body name="stick" pos="5.7 0 0">
            <joint name="stick" type="hinge" axis="0 -1 0" range="-2.5 -0.45"/>
            <inertial pos="1.45 0 0" mass="1000" diaginertia="80 800 800"/>
            <geom name="stick" type="capsule" fromto="0 0 0 2.9 0 0" size="0.25" rgba="0.9 0.7 0.1 1"/>
            <site name="stick_base" pos="0 0 0"/>
            <site name="stick_tip" pos="2.9 0 0"/>
            <!-- The empty bucket; its load is the payload body. -->
            <body name="bucket" pos="2.9 0 0">
              <inertial pos="0.35 0 -0.6" mass="900" diaginertia="150 150 150"/>
              <geom name="bucket" type="sphere" pos="0.35 0 -0.6" size="0.6" rgba="0.5 0.5 0.5 1"/>
              <site name="bucket" pos="0.35 0 -0.6"/>
              <body name="payload" pos="0.35 0 -0.6">
                <inertial pos="0 0 0" mass="1250" diaginertia="180 180 180"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <include file="worksite.xml"/>
  </worldbody>

  <custom>
    <numeric name="flow_limit" data="0.6 0.3 0.4"/>
  </custom>

  <!-- ctrl is the drive's torque, N m (the drive law keeps it within forcerange, the pressure limit);
       dynprm[0] is the valve's time constant, s. -->
  <default>
    <general gaintype="fixed" gainprm="1" biastype="none" dyntype="none" dynprm="0.1"/>
  </default>
  <actuator>
    <general name="swing" joint="swing" forcerange="-74000 74000"/>
    <general name="boom" joint="boom" forcerange="-550000 550000"/>
    <general name="stick" joint="stick" forcerange="-270000 270000"/>
  </actuator>
</mujoco>
