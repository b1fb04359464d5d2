<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fear_ros</name>
  <version>0.1.0</version>
  <description>
    Intrinsic Fear (Lipton et al.) as a ROS 2 safety layer for reinforcement learning: an environment
    node, a fear node that learns a danger score from states that preceded catastrophes, and a DQN
    agent node whose targets are penalised by that score.
  </description>
  <maintainer email="maintainers@fear-ros.invalid">fear_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Messages are standard common_interfaces types: no custom .msg package. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <!-- Only needed for the launch files (full ROS 2 installs); the fear-ros CLI does without them. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-psutil</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip rosdep keys. ale-py, opencv-python-headless and rosbags have no rosdep key:
       requirements.txt pins them together with everything above. -->
  <exec_depend>python3-pytorch-pip</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
