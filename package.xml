<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mapf_gpt_ros</name>
  <version>0.1.0</version>
  <description>MAPF-GPT-DDG as a ROS 2 fleet suite: a simulator node, per-agent and sharded
    transformer policy nodes, a Rerun recorder, a Python launcher and an offline training
    package (expert data, behavioural cloning, Delta Data Generation).</description>
  <maintainer email="maintainers@mapf-gpt-ros.invalid">MAPF-GPT-ROS maintainers</maintainer>
  <license>MIT</license>

  <!-- Exactly the ROS packages the Python code imports (mapf_gpt_ros/*.py). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>mapf_gpt_msgs</exec_depend>
  <!-- Python libraries by their rosdep keys (rosdep/python.yaml of ros/rosdistro, 2026-08).
       rerun-sdk, pyarrow and ray have no key there; they, and pinned versions of the rest,
       come from requirements.txt (scripts/setup.sh). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
