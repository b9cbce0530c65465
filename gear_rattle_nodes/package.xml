<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gear_rattle_nodes</name>
  <version>0.1.0</version>
  <description>rclpy nodes, hardware drivers, launcher, recorder and player of the gear rattle rig suite.</description>
  <maintainer email="maintainers@gear-rattle.example.org">Gear rattle rig team</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>gear_rattle_msgs</depend>
  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>rosgraph_msgs</depend>
  <depend>action_msgs</depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
