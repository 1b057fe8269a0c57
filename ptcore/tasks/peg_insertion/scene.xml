<!-- Peg-insertion task scene (no robot). World frame = robot base frame `base` at the origin, table top
     at z = 0. The board (body `board`, its origin the centre of the hole's mouth, z out of the board along
     the hole's axis) holds a square hole of 23 mm (the 20 mm peg: 1.5 mm radial clearance),
     35 mm deep, with a 4 mm 45-degree chamfer round its mouth; it is built of boxes (the
     walls, the chamfer slabs, the floor plate). ptcore.tasks.peg_insertion.scene.pose moves and tilts it.
     Tags: tag36h11 ids 20 and 21 on the board top either side of the hole (patch = 1.25 x tag size).
     Collision: scene geoms contype 1, conaffinity 3 (bit 2 = the robot's group); tags are visual. -->
<mujoco model="peg_insertion">
  <compiler angle="radian" texturedir="assets"/>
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
    <default class="tag">
      <geom type="mesh" contype="0" conaffinity="0" mass="0" group="1"/>
    </default>
  </default>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.42 0.42 0.44" rgb2="0.36 0.36 0.38" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="6 6" specular="0"/>
    <material name="table" rgba="0.62 0.5 0.38 1" specular="0.05"/>
    <material name="board" rgba="0.55 0.6 0.65 1" specular="0.1"/>
    <material name="stand" rgba="0.3 0.3 0.32 1" specular="0.05"/>
    <texture name="tag_20" type="2d" file="tag36h11_00020.png"/>
    <texture name="tag_21" type="2d" file="tag36h11_00021.png"/>
    <material name="tag_20" texture="tag_20" rgba="1 1 1 1" specular="0" shininess="0"/>
    <material name="tag_21" texture="tag_21" rgba="1 1 1 1" specular="0" shininess="0"/>
    <!-- unit square in its x-y plane; texcoord (0, 0) = top-left of the tag image at (-x, +y) -->
    <mesh name="tag_patch_20" vertex="-0.5 -0.5 0  0.5 -0.5 0  0.5 0.5 0  -0.5 0.5 0" face="0 1 2  0 2 3"
          texcoord="0 1  1 1  1 0  0 0" inertia="shell" scale="0.05 0.05 1"/>
    <mesh name="tag_patch_21" vertex="-0.5 -0.5 0  0.5 -0.5 0  0.5 0.5 0  -0.5 0.5 0" face="0 1 2  0 2 3"
          texcoord="0 1  1 1  1 0  0 0" inertia="shell" scale="0.05 0.05 1"/>
  </asset>
  <worldbody>
    <light name="top" pos="0.5 0 2.2" dir="0 0 -1" directional="true" diffuse="0.45 0.45 0.45" specular="0 0 0" castshadow="true"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor"/>
    <geom name="table" type="box" pos="0.35 0 -0.02" size="0.7 0.75 0.02" material="table"/>
    <geom name="table_leg" type="box" pos="0.35 0 -0.385" size="0.6 0.65 0.345" rgba="0.3 0.3 0.32 1"/>
    <camera name="camera" pos="1.1 0 0.7" xyaxes="0 1 0 -0.6 0 0.8" fovy="45"/>
    <!-- the stand under the board (visual: the board is fixed in the world) -->
    <geom name="stand" type="cylinder" fromto="0.5 0 0 0.5 0 0.03" size="0.015" material="stand" contype="0" conaffinity="0"/>

    <body name="board" pos="0.5 0 0.08">
      <geom name="wall_xp" type="box" pos="0.05575 0 -0.0195" size="0.04425 0.06 0.0155" material="board"/>
      <geom name="wall_xn" type="box" pos="-0.05575 0 -0.0195" size="0.04425 0.06 0.0155" material="board"/>
      <geom name="wall_yp" type="box" pos="0 0.03575 -0.0195" size="0.0115 0.02425 0.0155" material="board"/>
      <geom name="wall_yn" type="box" pos="0 -0.03575 -0.0195" size="0.0115 0.02425 0.0155" material="board"/>
      <geom name="top_xp" type="box" pos="0.05775 0 -0.002" size="0.04225 0.06 0.002" material="board"/>
      <geom name="top_xn" type="box" pos="-0.05775 0 -0.002" size="0.04225 0.06 0.002" material="board"/>
      <geom name="top_yp" type="box" pos="0 0.03775 -0.002" size="0.0155 0.02225 0.002" material="board"/>
      <geom name="top_yn" type="box" pos="0 -0.03775 -0.002" size="0.0155 0.02225 0.002" material="board"/>
      <geom name="floor_plate" type="box" pos="0 0 -0.0375" size="0.1 0.06 0.0025" material="board"/>
      <geom name="chamfer_xp" type="box" pos="0.0145 0 -0.003" size="0.00282843 0.0155 0.00141421" material="board" quat="0.923879533 -0 -0.382683432 -0"/>
      <geom name="chamfer_xn" type="box" pos="-0.0145 0 -0.003" size="0.00282843 0.0155 0.00141421" material="board" quat="0.923879533 0 0.382683432 0"/>
      <geom name="chamfer_yp" type="box" pos="0 0.0145 -0.003" size="0.0155 0.00282843 0.00141421" material="board" quat="0.923879533 0.382683432 0 0"/>
      <geom name="chamfer_yn" type="box" pos="0 -0.0145 -0.003" size="0.0155 0.00282843 0.00141421" material="board" quat="0.923879533 -0.382683432 -0 -0"/>
      <geom name="tag_20" class="tag" mesh="tag_patch_20" material="tag_20" pos="-0.065 0 0.0002"/>
      <site name="tag_20" pos="-0.065 0 0.0002" size="0.005"/>
      <geom name="tag_21" class="tag" mesh="tag_patch_21" material="tag_21" pos="0.065 0 0.0002"/>
      <site name="tag_21" pos="0.065 0 0.0002" size="0.005"/>
      <site name="hole" pos="0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
