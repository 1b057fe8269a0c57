<!-- Reshelving task scene (no robot). World frame = robot base frame `base` at the origin, table top
     at z = 0 (the robot stands on the table). Poses of the box, the shelf and the camera are the
     defaults; ptcore.sim.scenes.build_scene("reshelving", scene_params) moves them.
     Tags: tag36h11 id 0 on the box top, id 1 on the shelf slot. A tag patch (mesh `tag_patch_*`)
     includes the one-cell white border: black square = 0.8 x patch. Sites `tag_<id>` sit at the tag
     centres, x right / y up along the printed tag, z out of the face (OpenCV's marker frame).
     Collision: scene geoms contype 1, conaffinity 3 (bit 2 = the robot's group); tags are visual. -->
<mujoco model="reshelving">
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
  </default>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.42 0.42 0.44" rgb2="0.36 0.36 0.38" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="6 6" specular="0"/>
    <material name="table" rgba="0.62 0.5 0.38 1" specular="0.05"/>
    <material name="box" rgba="0.2 0.38 0.75 1" specular="0.1"/>
    <material name="shelf" rgba="0.78 0.76 0.72 1" specular="0.05"/>
    <texture name="tag_0" type="2d" file="tag36h11_00000.png"/>
    <texture name="tag_1" type="2d" file="tag36h11_00001.png"/>
    <material name="tag_0" texture="tag_0" rgba="1 1 1 1" specular="0" shininess="0"/>
    <material name="tag_1" texture="tag_1" rgba="1 1 1 1" specular="0" shininess="0"/>
    <!-- unit square in its x-y plane; texcoord (0, 0) = top-left of the tag image at (-x, +y) -->
    <mesh name="tag_patch_box" vertex="-0.5 -0.5 0  0.5 -0.5 0  0.5 0.5 0  -0.5 0.5 0" face="0 1 2  0 2 3"
          texcoord="0 1  1 1  1 0  0 0" inertia="shell" scale="0.07 0.07 1"/>
    <mesh name="tag_patch_slot" vertex="-0.5 -0.5 0  0.5 -0.5 0  0.5 0.5 0  -0.5 0.5 0" face="0 1 2  0 2 3"
          texcoord="0 1  1 1  1 0  0 0" inertia="shell" scale="0.07 0.07 1"/>
  </asset>
  <worldbody>
    <light name="top" pos="0.5 0 2.2" dir="0 0 -1" directional="true" diffuse="0.45 0.45 0.45" specular="0 0 0" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor"/>
    <geom name="table" type="box" pos="0.35 0 -0.02" size="0.7 0.75 0.02" material="table"/>
    <geom name="table_leg" type="box" pos="0.35 0 -0.385" size="0.6 0.65 0.345" rgba="0.3 0.3 0.32 1"/>
    <camera name="camera" pos="1.2 0 0.75" xyaxes="0 1 0 -0.6 0 0.8" fovy="45"/>

    <body name="box" pos="0.45 -0.18 0.04">
      <freejoint name="box_joint"/>
      <geom name="box_geom" type="box" size="0.035 0.035 0.04" material="box" mass="0.25"/>
      <geom name="tag_0" class="tag" mesh="tag_patch_box" material="tag_0" pos="0 0 0.0402"/>
      <site name="tag_0" pos="0 0 0.0402" size="0.005"/>
    </body>

    <body name="shelf" pos="0.55 0.2 0">
      <!-- origin on the table under the slot centre; the slot centre is on the board top -->
      <geom name="shelf_board" type="box" pos="0 0 0.14" size="0.13 0.18 0.01" material="shelf"/>
      <geom name="shelf_post_0" type="box" pos="0.11 0.16 0.065" size="0.015 0.015 0.065" material="shelf"/>
      <geom name="shelf_post_1" type="box" pos="-0.11 0.16 0.065" size="0.015 0.015 0.065" material="shelf"/>
      <geom name="shelf_post_2" type="box" pos="0.11 -0.16 0.065" size="0.015 0.015 0.065" material="shelf"/>
      <geom name="shelf_post_3" type="box" pos="-0.11 -0.16 0.065" size="0.015 0.015 0.065" material="shelf"/>
      <geom name="shelf_divider_0" type="box" pos="0 0.085 0.17" size="0.11 0.005 0.02" material="shelf"/>
      <geom name="shelf_divider_1" type="box" pos="0 -0.085 0.17" size="0.11 0.005 0.02" material="shelf"/>
      <geom name="tag_1" class="tag" mesh="tag_patch_slot" material="tag_1" pos="0 0 0.1502"/>
      <site name="tag_1" pos="0 0 0.1502" size="0.005"/>
      <site name="slot" pos="0 0 0.15" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
