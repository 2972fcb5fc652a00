# Bench profile of `ieds launch sim-can`: the python-can "virtual" bus with the bench emulator in
# the bridge's process (one process: python-can's virtual bus does not leave it), modelled as the
# CAN FD bench (1 Mbit/s arbitration, 4 Mbit/s data) like bench_virtual.yaml. Differences:
#   arming.max_torque_nm: 60 -- the emulator holds the scenario's initial operating point until
#     the bridge arms (docs/can.md, "Bridge node and bench emulator"), and the controller starts
#     bumplessly at that point's motor torque (about 40 N·m in the paper scenarios), so arming at
#     that torque is no torque step. A real bench keeps 1 N·m (bench_socketcan.yaml).
#   watchdog_age_ms: 100 and staleness 100/200 ms -- bridge, emulator and their bus share one
#     Python process (one GIL) on a 2-core machine shared with the controller and the recorder;
#     the bridge's main loop was measured to stall up to 50-150 ms under load (docs/can.md).
#     The hardware profiles keep 50 ms and 20 ms.
name: sim-can-virtual-fd
interface: virtual          # never udp_multicast: it leaves the machine and is refused
channel: ieds_sim_can       # bridge_sim_can.yaml overrides it: "unique" per process
bitrate: 1000000
fd: true
data_bitrate: 4000000
brs: true
dbc: null                   # null: the DBC shipped with the package (config/ieds_bench.dbc)
bus_load_limit_pct: 70
watchdog_age_ms: 100        # ROS command older than this: zero torque, disarm, ERROR
max_counter_delta: 7        # accept up to 6 lost frames; a backwards counter is stale
cycle_times_ms:
  # host -> motor controller / dynamometer
  MC_Command: 1
  MC_HarmonicVoltage: 1
  DYN_Command: 10
  HOST_Heartbeat: 100
  # motor controller / dynamometer -> host
  MC_Feedback1: 1
  MC_CurrentDQ: 1
  MC_HarmonicCurrent: 1
  MC_PhaseCurrentFD: 1      # 10 samples per frame: 10 kHz phase-current sampling
  MC_Status: 10
  DYN_Feedback: 1
  DYN_VehicleSim: 1         # the emulated vehicle's speed (road-load simulation)
  DYN_Status: 10
staleness_ms:               # default: 5 cycles, at least 20 ms; see the header
  MC_Feedback1: 100
  MC_CurrentDQ: 100
  MC_HarmonicCurrent: 100
  MC_PhaseCurrentFD: 100
  MC_Status: 200
  DYN_Feedback: 100
  DYN_VehicleSim: 100
  DYN_Status: 200
arming:
  required_feedback: [MC_Feedback1, MC_Status, DYN_Feedback]
  max_torque_nm: 60.0       # see the header: the emulator holds the operating point
  require_no_fault: true
drivetrain:
  gear_ratio: 8.5           # motor-side load torque x ratio = dynamometer (wheel-side) torque
  pole_pairs: 4
can_log: blf                # asc | blf | none, written beside the bag
periodic: auto              # the compiled engine (the emulator beside it on the in-process loopback); loop: Python
bus_options: {}             # extra can.Bus keyword arguments
