# Bench profile: python-can "virtual" bus (one process: bridge + bench emulator), modelled as the
# CAN FD bench (1 Mbit/s arbitration, 4 Mbit/s data) so the bus-load check means something.
# Times in milliseconds. Bus load: docs/can.md, section 3 (`ieds busload`).
name: virtual-fd
interface: virtual          # never udp_multicast: it leaves the machine and is refused
channel: ieds_bench         # tests use a unique channel per test
bitrate: 1000000
fd: true
data_bitrate: 4000000
brs: true
dbc: null                   # null: the DBC shipped with the package (config/ieds_bench.dbc)
bus_load_limit_pct: 70
watchdog_age_ms: 50         # ROS command older than this: zero torque, disarm, ERROR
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
staleness_ms:               # default: 5 cycles, at least 20 ms
  # Wider than on hardware (bench_socketcan.yaml: 20 ms): on the virtual bus the bridge and the
  # emulator share one Python process, and thread scheduling under the GIL delays frames by up to
  # ~45 ms on a loaded 2-core machine (~7 ms with sys.setswitchinterval(0.0005)); see docs/can.md.
  MC_Feedback1: 50
  MC_Status: 100
  DYN_Feedback: 50
  DYN_VehicleSim: 50
arming:
  required_feedback: [MC_Feedback1, MC_Status, DYN_Feedback]
  max_torque_nm: 1.0        # refuse to arm into a torque step larger than this
  require_no_fault: true
drivetrain:
  gear_ratio: 8.5           # motor-side load torque x ratio = dynamometer (wheel-side) torque
  pole_pairs: 4
can_log: blf                # asc | blf | none, written beside the bag
periodic: auto              # python-can virtual: the Python host loop (auto); bus/thread: BenchBus
bus_options: {}             # extra can.Bus keyword arguments
