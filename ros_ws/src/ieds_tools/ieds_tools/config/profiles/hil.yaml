# Launch profile `hil`: the PD-HCI controller + the bridge against a real bench on a real bus
# (bench profile in bridge_node.yaml: bench_socketcan.yaml, SocketCAN can0, classic 500 kbit/s;
# other adapters: another bench profile, e.g. --set bridge_node:profile=my_bench.yaml), plus
# the recorder with --record. No emulator, no automatic arming: the operator arms through the
# bridge's ~/arm service (std_srvs/srv/Trigger). Real time only. Read by `ieds launch hil`.
profile: hil
description: controller + bridge on a real bench bus (operator arms; real time)
primary: bridge_node             # the run ends when the bridge stops (duration or SIGINT)
nodes:
  - name: bridge_node
    package: ieds_bench_bridge
    executable: bridge_node
    parameters:
      - ieds_bench_bridge:config/bridge_node.yaml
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
