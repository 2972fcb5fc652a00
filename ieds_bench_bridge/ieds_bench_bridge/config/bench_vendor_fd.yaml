# Example bench of docs/can.md ("Bringing your own bench"), CAN FD variant: a fictional inverter
# and dynamometer (vendor_example.dbc, 29-bit ids) mapped onto the bridge's roles by
# vendor_example_map.yaml; the loop at 1 kHz. `ieds launch sim-can --bench-profile
# bench_vendor_fd.yaml` runs the controller against this layout with the bench emulator speaking
# it (sim-can-2p and hil take the same option; the launcher puts sim-can on the in-process
# virtual bus and sim-can-2p on ieds_local, hil uses the interface below).
#
# The bus: CAN FD 1 Mbit/s nominal, 8 Mbit/s data. 29-bit ids cost 19 arbitration bits more per
# frame than ours, so 4 Mbit/s data (our bench's) would carry 85 % and is refused
# (bus_load_limit_pct); at 8 Mbit/s the load is 66 % (`ieds can-map --check` prints it).
#
# Like bench_sim_can.yaml this one is set up for the emulated bench: arming at the controller's
# starting torque (the emulator holds the operating point), a 100 ms watchdog and wide
# staleness for the one-process bench. A real bench of this kind: interface socketcan, channel
# can0, arming.max_torque_nm 1, watchdog_age_ms 50, staleness 20 ms.
name: vendor-example-fd
interface: virtual                # hil: socketcan (can0 set to 1M/8M, fd on)
channel: ieds_vendor_fd
bitrate: 1000000
fd: true
data_bitrate: 8000000
brs: true
dbc: vendor_example.dbc
mapping: vendor_example_map.yaml
bus_load_limit_pct: 70
watchdog_age_ms: 100
max_counter_delta: 7
cycle_times_ms:
  # bench PC -> inverter / dynamometer
  PC_InvCtrl: 1
  PC_InvHarm: 1
  PC_DynoCmd: 10
  PC_Alive: 100
  # inverter / dynamometer -> bench PC
  INV_Fast: 1
  INV_Currents: 1
  INV_Harmonic: 1
  INV_PhaseFD: 1                  # 10 samples per frame: 10 kHz phase currents
  INV_Status: 10                  # multiplexed: each page every 20 ms
  DYNO_Fast: 1
  DYNO_VehSim: 1
  DYNO_Status: 10
staleness_ms:
  INV_Fast: 100
  INV_Currents: 100
  INV_Harmonic: 100
  INV_PhaseFD: 100
  INV_Status: 200
  DYNO_Fast: 100
  DYNO_VehSim: 100
  DYNO_Status: 200
arming:
  required_feedback: [INV_Fast, INV_Status, DYNO_Fast]
  max_torque_nm: 60.0             # the emulator holds the operating point (bench_sim_can.yaml)
  require_no_fault: true
drivetrain:
  gear_ratio: 8.5
  pole_pairs: 4
  wheel_radius_m: 0.315           # the vehicle speed comes in km/h
can_log: blf
periodic: auto
bus_options: {}
