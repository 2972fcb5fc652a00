# Bench profile: SocketCAN can0, classic CAN 500 kbit/s.
# A classic 8-byte frame costs up to 135 bits (270 us at 500 kbit/s), so the bus carries at most
# ~3700 such frames/s: the 1 kHz loop does not fit (refused). This profile runs the loop frames
# at 250 Hz (4 ms) and sends one phase-current sample set per 10 ms (MC_PhaseCurrent). Bus loads:
# docs/can.md, section 3 (`ieds busload`).
#
# CAN FD variant (recommended for the 1 kHz loop), e.g. can0 set up with
#   ip link set can0 type can bitrate 1000000 dbitrate 4000000 fd on
# change:  bitrate: 1000000, fd: true, data_bitrate: 4000000, every loop frame to 1 ms,
# and MC_PhaseCurrent -> MC_PhaseCurrentFD: 1 (10 samples per frame).
# See bench_virtual.yaml, which models exactly that bus.
#
# Other adapters need only other interface/channel values, e.g.
#   interface: pcan,   channel: PCAN_USBBUS1
#   interface: kvaser, channel: 0
#   interface: vector, channel: 0, bus_options: {app_name: CANalyzer}
#   interface: slcan,  channel: /dev/ttyACM0
name: socketcan-classic-500k
interface: socketcan
channel: can0
bitrate: 500000             # informative for socketcan: the kernel link sets the bit rate
fd: false
dbc: null
bus_load_limit_pct: 70
watchdog_age_ms: 50
max_counter_delta: 7
cycle_times_ms:
  MC_Command: 4
  MC_HarmonicVoltage: 4
  DYN_Command: 10
  HOST_Heartbeat: 100
  MC_Feedback1: 4
  MC_CurrentDQ: 4
  MC_HarmonicCurrent: 4
  MC_PhaseCurrent: 10
  MC_Status: 10
  DYN_Feedback: 4
  DYN_Status: 10
staleness_ms:
  MC_Feedback1: 20
  MC_Status: 50
  DYN_Feedback: 20
arming:
  required_feedback: [MC_Feedback1, MC_Status, DYN_Feedback]
  max_torque_nm: 1.0
  require_no_fault: true
drivetrain:
  gear_ratio: 8.5
  pole_pairs: 4
can_log: blf
periodic: auto              # the compiled engine on the socket (docs/can.md); loop: Python
bus_options: {}
