# bridge_node settings (ieds_bench_bridge/bridge_node.py declares and validates every key; units
# in the names). The bus, DBC, cycle times, watchdog age, staleness and arming rules come from
# the bench profile named here (docs/can.md section 4). These defaults are the hardware case
# (`ieds launch hil`): no emulator, arming only through the ~/arm service. `ieds launch sim-can`
# adds bridge_sim_can.yaml on top.
/bridge_node:
  ros__parameters:
    profile: bench_socketcan.yaml  # bench profile (bare name: the package's config directory)
    interface: ""                  # override the profile's interface ("" = the profile's)
    channel: ""                    # override the profile's channel ("unique": a fresh virtual
                                   # channel name for this process)
    can_log_path: ""               # CAN log beside the bag (.asc/.blf or a directory); "" none
    auto_arm: "off"                # off | once | always (emulated benches only)
    wait_for_recorder: false       # publish states / arm only once the recorder is ready
    end_on_trip: false             # a safety trip after arming ends the run (exit 3)
    duration_s: 0.0                # run length [s] (0: until SIGINT/SIGTERM)
    diagnostics_period_s: 1.0      # /diagnostics period (plus one message per transition)
    progress_period_s: 0.5         # IEDS_PROGRESS lines for the launcher (0 = off)
    supervise_period_s: 0.01       # staleness / state-change checks, auto-arm attempts
    state_qos:
      reliability: reliable        # as the plant: a bag of the bench must be complete
      depth: 100
    batch_periods: 10              # sets per current_abc_batch / time_reference (/clock in
                                   # lockstep): contract v2
    publish_batches: true          # current_abc_batch from MC_PhaseCurrentFD (FD benches)
    publish_time_reference: true   # /ieds/bench/time_reference: hardware stamp every
                                   # batch_periods sets
    state_set: [""]                # "" = the received messages with the shortest cycle
    switch_interval_s: 0.001       # sys.setswitchinterval (0 = Python's default 5 ms): the
                                   # DDS thread (commands) and the host loop share one GIL
    bus_thread: auto               # with emulator.enabled: shared (the emulator's thread also
                                   # sends/takes the host's frames) | separate (the host loop in
                                   # a thread of its own, as on hardware) | auto (shared on a
                                   # virtual bus)
    emulator:
      enabled: false               # bench emulator in this process (virtual bus only)
      scenario: ""                 # initial operating point, road load, duration from it
      parameter_set: paper         # plant parameters of the emulated bench
      plant_scales: [""]           # section.field=FACTOR, e.g. drivetrain.i_m=1.03
      plant_overrides: [""]        # section.field=VALUE
      config: ""                   # emulator YAML (latency, jitter, drops, noise, bias, faults)
      initial_speed_rad_s: 0.0
      initial_load_nm: 0.0
      road_load: true
      latency_ms: -1.0             # -1: the configuration file's value
      jitter_ms: -1.0
      drop_rate: -1.0
      noise: [""]                  # SIGNAL=STD, e.g. dyn_shaft_torque_nm=0.5
      bias: [""]                   # SIGNAL=OFFSET, e.g. dyn_shaft_torque_nm=5.0
      seed: -1
