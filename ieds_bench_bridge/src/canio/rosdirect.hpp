// ROS direct: the engine takes /ieds/command and publishes /ieds/state itself, so the
// interpreter leaves the 1 kHz period (the bridge node, real time, compiled CAN path).
//
// The engine calls three rcl functions whose addresses the owner resolved in the librcl its
// process already loaded (Python: ctypes), on a subscription and a publisher the owner created
// through rclpy: no link-time dependency on ROS, the same build with or without it. The structs
// below are rcutils' serialized message (rcutils_uint8_array_t) and allocator, whose layout has
// not changed since ROS 2 Dashing.
//
// What stays with the owner (the Python safety core): every decision but the period's routine.
// A command the engine cannot take as it stands -- not the fixed layout, a NaN or inf, a value
// beyond its limit (a clamp to report), the node inactive -- is handed over whole (forwarded);
// the owner decides and pushes the result back (apply_command). A frame of a status message
// (faults, e-stop) wakes the owner at once. The owner reads the commands taken (their number,
// the newest) before every decision it makes, so its watchdog and counters see what the engine
// saw.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace canio {

struct RcutilsAllocator {
  void* (*allocate)(size_t size, void* state);
  void (*deallocate)(void* pointer, void* state);
  void* (*reallocate)(void* pointer, size_t size, void* state);
  void* (*zero_allocate)(size_t number_of_elements, size_t size_of_element, void* state);
  void* state;
};

struct SerializedMessage {  // rcl_serialized_message_t
  uint8_t* buffer;
  size_t buffer_length;
  size_t buffer_capacity;
  RcutilsAllocator allocator;
};

using RclTakeSerialized = int32_t (*)(const void* subscription, SerializedMessage* message,
                                      void* message_info, void* allocation);
using RclPublishSerialized = int32_t (*)(const void* publisher, const SerializedMessage* message,
                                         void* allocation);
using RclEventCallback = void (*)(const void* user_data, size_t number_of_events);
using RclSetOnNewMessage = int32_t (*)(const void* subscription, RclEventCallback callback,
                                       const void* user_data);
constexpr int32_t kRclOk = 0;
constexpr int32_t kRclSubscriptionTakeFailed = 401;

// A state value's source: NaN, a decoded value (index into the latest values), an unwrapped
// angle (index into StatePlan::angles, NaN before its first frame), a value times a factor.
enum SourceKind : int { kSrcNan = 0, kSrcValue = 1, kSrcAngle = 2, kSrcScaled = 3 };
struct Source {
  int kind = kSrcNan;
  int idx = -1;
  double factor = 1.0;
};

// One double of the state message: at byte `offset`, `a` -- or, by `cond`, `b`:
// kCondRx: `a` once message `cond_msg` was received, else `b`; kCondNan: `b` where `cond_src`
// is NaN, else `a`.
enum CondKind : int { kCondNone = 0, kCondRx = 1, kCondNan = 2 };
struct StateSlot {
  int offset = 0;
  int cond = kCondNone;
  int cond_msg = -1;
  Source cond_src, a, b;
};

// An angle unwrapped from its wrapped value with the measured speed (the core's _Unwrapper):
// updated at every accepted frame of `msg`.
struct AngleSpec {
  int msg = -1;
  int angle_idx = -1;
  int speed_idx = -1;  // -1: speed 0
};

struct Unwrapped {
  bool have = false;
  double angle = 0.0, t_s = 0.0, speed = 0.0;
};

struct StatePlan {
  std::vector<uint8_t> tmpl;   // the message, constant parts filled (names, NaN channels)
  int stamp_offset = 0;        // int32 sec, uint32 nanosec
  std::vector<StateSlot> slots;
  std::vector<AngleSpec> angles;
  // the stamp: host receive time of the set + mono_to_wall, de-jittered (StampSmoother)
  bool smooth = true;
  int64_t period_ns = 1000000;
  double alpha = 0.02;
  int64_t resync_ns = 5000000;
  int64_t mono_to_wall_ns = 0;
};

// /ieds/command: JointState of fixed layout (ieds_common.cdr.command_layout).
struct CommandPlan {
  std::vector<uint8_t> tmpl;
  std::vector<std::pair<int, int>> spans;  // [start, end) bytes that must equal tmpl
  int stamp_offset = 0;
  int pos_offset = 0;                      // the positions (doubles)
  int n_pos = 0;
  int i_torque = 0;
  std::array<int, 4> i_harmonic{{-1, -1, -1, -1}};
  bool has_harmonic = true;                // false: the bench has no harmonic voltages (0 V)
  double torque_limit = 0.0, harmonic_limit = 0.0;  // beyond: forwarded (the owner clamps)
  int64_t watchdog_ns = 0;
  std::vector<int> event_msgs;             // the command's messages (sent at once)
  // per event message: (payload position, source: 0 torque, 1..4 the harmonic voltages)
  std::vector<std::vector<std::pair<int, int>>> signals;
};

// What the engine did with the commands since the owner last asked.
struct CommandReport {
  uint64_t taken = 0;       // commands the engine took itself
  uint64_t disarmed = 0;    // of them, while the window was shut (not on the bus)
  uint64_t forwarded = 0;   // handed to the owner
  bool have_last = false;   // the newest command applied (taken, or pushed back by the owner)
  std::array<double, 5> last{};  // torque, harmonic d5, q5, d7, q7
  int64_t last_rx_ns = 0;
  int64_t last_stamp_ns = 0;
  uint64_t last_epoch = 0;
  bool last_armed = false;  // it went into the live content of arming last_epoch
  std::vector<int64_t> gaps_ns;     // between two commands taken
  std::vector<int64_t> latency_ns;  // receive -> frames sent
  std::vector<std::pair<int64_t, int64_t>> stamps;  // (round(100 torque), stamp) when recorded
};

}  // namespace canio
