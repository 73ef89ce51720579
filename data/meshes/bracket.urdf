<?xml version="1.0"?>
<!-- A user's part as a URDF: the bracket of bracket.stl (a file in millimetres, hence the mesh scale). -->
<robot name="bracket">
  <link name="bracket">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/>
    </inertial>
    <visual>
      <geometry><mesh filename="bracket.stl" scale="0.001 0.001 0.001"/></geometry>
    </visual>
    <collision>
      <geometry><mesh filename="bracket.stl" scale="0.001 0.001 0.001"/></geometry>
    </collision>
  </link>
</robot>
