# Launch profile `sim`: the plant and the PD-HCI controller over DDS, plus the recorder with
# --record. Read by `ieds launch sim` (ieds_tools/launch.py) and by
# ros_ws/src/ieds_bringup/launch/sim.launch.py (full ROS 2 installs); tests/test_launch.py keeps
# them consistent. Parameter files are `package:path` inside the package (installed to
# share/<package>/<path> by colcon).
profile: sim
description: simulated plant + controller (lockstep or real time), optional recorder
primary: plant_node              # the run ends when this node exits
nodes:
  - name: plant_node
    package: ieds_plant
    executable: plant_node
    parameters:
      - ieds_plant:config/plant_node.yaml
  - name: controller_node
    package: ieds_controller
    executable: controller_node
    parameters:
      - ieds_controller:config/controller.yaml
      - ieds_controller:config/controller_node.yaml
  - name: recorder_node
    package: ieds_tools
    executable: recorder_node
    parameters:
      - ieds_tools:config/recorder_node.yaml
    when: record                 # only with --record NAME
