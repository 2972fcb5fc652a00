# Example bench of docs/can.md ("Bringing your own bench"), classic CAN variant: the same
# inverter and dynamometer (vendor_example.dbc, vendor_example_map.yaml) on a classic 500 kbit/s
# bus. A classic 8-byte frame with a 29-bit id takes up to 160 bits (320 µs), so the loop runs at
# 4 ms (250 Hz), status and the single phase-current sample at 10 ms: 68 % of the bus (limit
# 70 %); at 1 ms it would be 272 % (refused). No phase-current batch: no THD from the bag.
#
# Set up for the emulated bench like bench_vendor_fd.yaml (see there for a real bench).
name: vendor-example-classic
interface: virtual                # hil: socketcan, can0 at 500 kbit/s
channel: ieds_vendor_classic
bitrate: 500000
fd: false
dbc: vendor_example.dbc
mapping: vendor_example_map.yaml
bus_load_limit_pct: 70
watchdog_age_ms: 100
max_counter_delta: 7
cycle_times_ms:
  PC_InvCtrl: 4
  PC_InvHarm: 4
  PC_DynoCmd: 10
  PC_Alive: 100
  INV_Fast: 4
  INV_Currents: 4
  INV_Harmonic: 4
  INV_Phase: 10
  INV_Status: 10
  DYNO_Fast: 4
  DYNO_VehSim: 4
  DYNO_Status: 10
staleness_ms:
  INV_Fast: 100
  INV_Currents: 100
  INV_Harmonic: 100
  INV_Phase: 200
  INV_Status: 200
  DYNO_Fast: 100
  DYNO_VehSim: 100
  DYNO_Status: 200
arming:
  required_feedback: [INV_Fast, INV_Status, DYNO_Fast]
  max_torque_nm: 60.0
  require_no_fault: true
drivetrain:
  gear_ratio: 8.5
  pole_pairs: 4
  wheel_radius_m: 0.315
can_log: blf
periodic: auto
bus_options: {}
