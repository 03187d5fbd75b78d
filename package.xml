<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>coadapt_ros</name>
  <version>0.1.0</version>
  <description>
    Co-active learning to adapt humanoid movement for manipulation (Mao, Baras, Yang,
    Fermueller 2016) for a Baxter-style 7-DOF arm: ProMP imitation, MPC adaptation solved as
    sequential QPs with OSQP, and reward learning from user corrections, as rclpy nodes with a
    PyBullet stand-in for the robot.
  </description>
  <maintainer email="maintainers@coadapt-ros.invalid">coadapt_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key resolves with rosdep for Jazzy (test/test_packaging.py checks them against
       test/data/rosdep-keys.txt, a copy of the keys ros/rosdistro defines). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pybullet-pip</exec_depend>
  <exec_depend>python3-yourdfpy-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- osqp (the QP solver, 1.x) has no rosdep key: pip install "osqp>=1,<2" (README). -->
  <!-- clarabel (the whole-trajectory QPs) and daqp (the MPC window QPs before OSQP) have no
       rosdep key: pip install "clarabel>=0.11,<0.12" "daqp>=0.11,<0.12" (README). -->
  <!-- threadpoolctl (optional: adapt() runs BLAS on one thread) has no rosdep key:
       pip install threadpoolctl (README). -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-setuptools</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>
  <!-- mcap (the MCAP reader the bag tests check bags with) has no rosdep key:
       pip install mcap (README). -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
