<!-- Cleaning task scene (no robot): a surface patch on the table, a MuJoCo height field. World frame
     = robot base `base` at the origin, table top at z = 0. ptcore.sim.scenes.build_scene("cleaning",
     params) sets its footprint, yaw and height function (flat, tilted, raised, curved, bumpy); the
     elevation below is a flat placeholder. The surface is observed as a point cloud /scene/points.
     Collision: scene geoms contype 1, conaffinity 3 (bit 2 = the robot's group). -->
<mujoco model="cleaning">
  <compiler angle="radian"/>
  <option timestep="0.002" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="1024" offheight="768"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <map znear="0.02" zfar="10"/>
    <quality shadowsize="4096"/>
  </visual>
  <default>
    <geom contype="1" conaffinity="3" friction="0.6 0.005 0.0001"/>
    <site group="5"/>
  </default>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.42 0.42 0.44" rgb2="0.36 0.36 0.38" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="6 6" specular="0"/>
    <material name="table" rgba="0.62 0.5 0.38 1" specular="0.05"/>
    <material name="surface" rgba="0.55 0.72 0.6 1" specular="0.15"/>
    <hfield name="surface" nrow="3" ncol="3" size="0.18 0.14 0.04 0.01" elevation="1 1 1 1 1 1 1 1 1"/>
  </asset>
  <worldbody>
    <light name="top" pos="0.5 0 2.2" dir="0 0 -1" directional="true" diffuse="0.45 0.45 0.45" specular="0 0 0" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor"/>
    <geom name="table" type="box" pos="0.35 0 -0.02" size="0.7 0.75 0.02" material="table"/>
    <geom name="table_leg" type="box" pos="0.35 0 -0.385" size="0.6 0.65 0.345" rgba="0.3 0.3 0.32 1"/>
    <camera name="camera" pos="1.1 0 0.75" xyaxes="0 1 0 -0.6 0 0.8" fovy="45"/>
    <body name="surface" pos="0.55 0 0">
      <geom name="surface" type="hfield" hfield="surface" material="surface"/>
      <site name="surface_center" pos="0 0 0.04" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
