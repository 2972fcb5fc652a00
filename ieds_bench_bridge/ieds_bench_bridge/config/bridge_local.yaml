# bridge_node of the two-process emulated bench (`ieds launch sim-can-2p`), on top of
# bridge_node.yaml: the "ieds_local" bus between processes (bench_local.yaml) with the bench
# emulator in a process of its own (`ieds bench-emulator`, not in this node), armed automatically
# once the controller's commands arrive (no operator). The launcher gives bridge and emulator one
# channel per run. Real time only: no emulator here to tick in lockstep; the run's duration counts
# wall time from the first arming.
/bridge_node:
  ros__parameters:
    profile: bench_local.yaml      # ieds_local CAN FD 1M/4M, loop frames at 1 ms
    channel: unique                # the launcher overrides it with the run's channel
    auto_arm: once                 # arm when commands arrive; a watchdog trip stays disarmed
    end_on_trip: true              # ... and ends the run with exit code 3 (never a hang)
    emulator:
      enabled: false               # the emulator is the launch profile's bench_emulator process
