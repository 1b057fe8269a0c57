<!-- Dressing task scene (no robot): a mannequin arm of capsules (upper arm, forearm, hand) lying
     horizontally in front of the robot, held by a torso post at the shoulder. World frame = robot
     base `base` at the origin, table top at z = 0. ptcore.sim.scenes.build_scene("dressing", params)
     poses it (shoulder position, arm yaw, elbow and wrist flexion about the vertical).
     Tags (tag36h11, patch = 1.25 x black square, facing up): id 10 shoulder, 11 elbow, 12 wrist,
     13 hand; sites `tag_<id>` at their centres (x right, y up along the printed tag, z out of the
     face). Sites `shoulder`, `elbow`, `wrist`, `hand_tip` on the arm axis.
     Collision: scene geoms contype 1, conaffinity 3 (bit 2 = the robot's group); tags are visual. -->
<mujoco model="dressing">
  <compiler angle="radian" texturedir="assets"/>
  <option timestep="0.002" gravity="0 0 -9.81"/>
  <visual>
    <global offwidth="1024" offheight="768"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <map znear="0.02" zfar="10"/>
    <quality shadowsize="4096"/>
  </visual>
  <default>
    <geom contype="1" conaffinity="3" friction="1 0.005 0.0001"/>
    <site group="5"/>
    <default class="tag">
      <geom type="mesh" contype="0" conaffinity="0" mass="0" group="1"/>
    </default>
    <default class="skin">
      <geom material="skin"/>
    </default>
    <default class="plate">
      <geom type="box" size="0.042 0.042 0.002" material="plate"/>
    </default>
  </default>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.42 0.42 0.44" rgb2="0.36 0.36 0.38" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="6 6" specular="0"/>
    <material name="table" rgba="0.62 0.5 0.38 1" specular="0.05"/>
    <material name="skin" rgba="0.85 0.7 0.58 1" specular="0.1"/>
    <material name="plate" rgba="0.3 0.3 0.3 1" specular="0"/>
    <texture name="tag_10" type="2d" file="tag36h11_00010.png"/>
    <texture name="tag_11" type="2d" file="tag36h11_00011.png"/>
    <texture name="tag_12" type="2d" file="tag36h11_00012.png"/>
    <texture name="tag_13" type="2d" file="tag36h11_00013.png"/>
    <material name="tag_10" texture="tag_10" rgba="1 1 1 1" specular="0" shininess="0"/>
    <material name="tag_11" texture="tag_11" rgba="1 1 1 1" specular="0" shininess="0"/>
    <material name="tag_12" texture="tag_12" rgba="1 1 1 1" specular="0" shininess="0"/>
    <material name="tag_13" texture="tag_13" rgba="1 1 1 1" specular="0" shininess="0"/>
    <mesh name="tag_patch" vertex="-0.5 -0.5 0  0.5 -0.5 0  0.5 0.5 0  -0.5 0.5 0" face="0 1 2  0 2 3"
          texcoord="0 1  1 1  1 0  0 0" inertia="shell" scale="0.08 0.08 1"/>
  </asset>
  <worldbody>
    <light name="top" pos="0.5 0 2.2" dir="0 0 -1" directional="true" diffuse="0.45 0.45 0.45" specular="0 0 0" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor"/>
    <geom name="table" type="box" pos="0.35 0 -0.02" size="0.7 0.75 0.02" material="table"/>
    <geom name="table_leg" type="box" pos="0.35 0 -0.385" size="0.6 0.65 0.345" rgba="0.3 0.3 0.32 1"/>
    <camera name="camera" pos="1.15 0 0.75" xyaxes="0 1 0 -0.6 0 0.8" fovy="45"/>

    <!-- upper arm frame: origin at the shoulder joint, x along the upper arm, z up -->
    <body name="upper_arm" pos="0.5 0.3 0.2" quat="0.7071068 0 0 -0.7071068">
      <geom name="shoulder_ball" class="skin" type="sphere" size="0.05"/>
      <geom name="upper_arm" class="skin" type="capsule" fromto="0 0 0 0.24 0 0" size="0.045"/>
      <geom name="torso" class="skin" type="box" pos="-0.13 0 -0.03" size="0.07 0.11 0.1"/>
      <geom name="torso_post" type="cylinder" fromto="-0.13 0 -0.2 -0.13 0 -0.13" size="0.03" rgba="0.3 0.3 0.32 1"/>
      <site name="shoulder" pos="0 0 0" size="0.006"/>
      <geom name="plate_10" class="plate" pos="0 0 0.054"/>
      <geom name="tag_10" class="tag" mesh="tag_patch" material="tag_10" pos="0 0 0.0562"/>
      <site name="tag_10" pos="0 0 0.0562" size="0.005"/>
      <!-- forearm frame: origin at the elbow, rotated about z by the elbow flexion -->
      <body name="forearm" pos="0.24 0 0">
        <geom name="elbow_ball" class="skin" type="sphere" size="0.042"/>
        <geom name="forearm" class="skin" type="capsule" fromto="0 0 0 0.22 0 0" size="0.038"/>
        <site name="elbow" pos="0 0 0" size="0.006"/>
        <geom name="plate_11" class="plate" pos="0 0 0.054"/>
        <geom name="tag_11" class="tag" mesh="tag_patch" material="tag_11" pos="0 0 0.0562"/>
        <site name="tag_11" pos="0 0 0.0562" size="0.005"/>
        <!-- hand frame: origin at the wrist, rotated about z by the wrist flexion -->
        <body name="hand" pos="0.22 0 0">
          <geom name="hand" class="skin" type="capsule" fromto="0 0 0 0.11 0 0" size="0.032"/>
          <site name="wrist" pos="0 0 0" size="0.006"/>
          <site name="hand_tip" pos="0.142 0 0" size="0.006"/>
          <geom name="plate_12" class="plate" pos="-0.01 0 0.054"/>
          <geom name="tag_12" class="tag" mesh="tag_patch" material="tag_12" pos="-0.01 0 0.0562"/>
          <site name="tag_12" pos="-0.01 0 0.0562" size="0.005"/>
          <geom name="plate_13" class="plate" pos="0.085 0 0.054"/>
          <geom name="tag_13" class="tag" mesh="tag_patch" material="tag_13" pos="0.085 0 0.0562"/>
          <site name="tag_13" pos="0.085 0 0.0562" size="0.005"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
