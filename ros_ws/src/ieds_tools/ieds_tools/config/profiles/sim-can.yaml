# Launch profile `sim-can`: the PD-HCI controller + the bridge over a CAN bus without hardware:
# the bench emulator (the plant behind the bench DBC) runs inside the bridge's process on
# python-can's virtual bus (which connects buses of one process only), plus the recorder with
# --record. Lockstep by default (the bridge ticks the emulator on the controller's answers), or
# --mode realtime (the emulator's own wall-clock thread). Read by `ieds launch sim-can`
# (ieds_tools/launch.py). Parameter files are `package:path` inside the package.
profile: sim-can
description: controller + bridge + in-process bench emulator on a virtual CAN FD bus (lockstep or real time)
primary: bridge_node             # the run ends when the bridge has run the scenario's duration
nodes:
  - name: bridge_node
    package: ieds_bench_bridge
    executable: bridge_node
    parameters:
      - ieds_bench_bridge:config/bridge_node.yaml
      - ieds_bench_bridge:config/bridge_sim_can.yaml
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
