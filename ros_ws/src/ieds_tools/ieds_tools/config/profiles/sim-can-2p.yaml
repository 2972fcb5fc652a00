# Launch profile `sim-can-2p`: sim-can with the bench emulator in a process of its own. The
# emulator (`ieds bench-emulator`, no ROS) and the bridge talk over the "ieds_local" bus
# (Unix-domain sockets between the processes of this machine: a stand-in for socketcan on vcan0,
# docs/can.md), so the emulator's 1 kHz tick no longer shares a GIL with the bridge. Real time
# only. `ieds launch` gives bridge and emulator one channel per run and the emulator the
# scenario's initial operating point and parameter set; the run ends when the bridge has run the
# duration (wall time from its first arming), and the emulator is stopped with the others.
profile: sim-can-2p
description: controller + bridge + bench emulator process on the ieds_local CAN FD bus (real time)
primary: bridge_node
nodes:
  - name: bench_emulator
    kind: command                # an `ieds` command, not a ROS node
    package: ieds_tools
    executable: bench-emulator
    args: [--profile, bench_local.yaml]
  - name: bridge_node
    package: ieds_bench_bridge
    executable: bridge_node
    parameters:
      - ieds_bench_bridge:config/bridge_node.yaml
      - ieds_bench_bridge:config/bridge_local.yaml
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
      - ieds_tools:config/recorder_bench.yaml
    when: record                 # only with --record NAME
