# bridge_node on the emulated bench (`ieds launch sim-can`), on top of bridge_node.yaml: the
# python-can virtual bus with the bench emulator in the bridge's process, armed automatically
# once the controller's commands arrive (no operator), one virtual channel per process.
/bridge_node:
  ros__parameters:
    profile: bench_sim_can.yaml    # virtual CAN FD 1M/4M, loop frames at 1 ms
    channel: unique
    auto_arm: once                 # arm when commands arrive; a watchdog trip stays disarmed
    end_on_trip: true              # ... and ends the run with exit code 3 (never a hang)
    switch_interval_s: 0.001       # bridge + emulator share one GIL: switch threads faster
    emulator:
      enabled: true
      config: ""                   # ideal bench; see emulator_reference_bench.yaml
      vehicle: road                # the dyno's road-load simulation: the paper's vehicle
