// The compiled CAN path of the bench bridge: frames, the DBC plan (bit layouts, protection),
// the send schedule. No Python, no ROS: the Python package compiles the plan from the DBC
// (ieds_bench_bridge/can/native.py) and hands it over; this code only executes it.
//
// Semantics mirror the Python reference implementation exactly (ieds_bench_bridge/can/
// codec.py, layout.py, schedule.py): the same rounding (ties to even, as Python's round), the
// same checks in the same order, the same token bucket. The tests compare both on random
// inputs and bytes.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

namespace canio {

constexpr int kMaxData = 64;

// Frame flags (the ieds_local wire format's, plus kTx for the CAN log).
enum : uint8_t {
  kExtended = 1 << 0,
  kRemote = 1 << 1,
  kError = 1 << 2,
  kFd = 1 << 3,
  kBrs = 1 << 4,
  kEsi = 1 << 5,
  kTx = 1 << 6,  // sent by this endpoint (log direction)
};

struct Frame {
  uint32_t id = 0;
  uint8_t flags = 0;
  uint8_t len = 0;
  std::array<uint8_t, kMaxData> data{};
  int64_t mono_ns = 0;  // host receive (or send) time, CLOCK_MONOTONIC [ns]
  double wall_s = 0.0;  // interface / sender stamp, seconds since the epoch
};

int64_t monotonic_ns();
double wall_s();

// Why a received frame was rejected, in the order the checks run (= Python's RejectReason).
enum class Reject : int {
  kNone = -1,
  kUnknownId = 0,
  kWrongFormat,
  kWrongLength,
  kBadCrc,
  kReservedBits,
  kUndecodable,
  kOutOfRange,
  kRepeatedCounter,
  kStaleCounter,
  kCount
};
const char* reject_name(Reject r);

// One signal's field and conversion.
struct SignalPlan {
  std::string name;
  int shift = 0;           // LSB position in the payload integer of its byte order [bit]
  int length = 1;          // [bit]
  bool big_endian = false; // Motorola
  bool is_signed = false;
  int float_bits = 0;      // 0: integer, 32/64: IEEE float raw
  double scale = 1.0;
  double offset = 0.0;
  int64_t raw_min = 0;     // encodable / accepted raw range
  int64_t raw_max = 0;
  bool check_range = false;  // decode rejects raws outside [raw_min, raw_max]
  bool wraps = false;        // angle-like: encode wraps modulo the range
  double minimum = 0.0;      // raw_min * scale + offset (wrap origin)
  int64_t mux_value = -1;    // present only when the selector has this value (-1: always)
  // derived: payload bit (byte * 8 + bit) of raw bit i
  std::vector<uint16_t> bits;
};

enum class Checksum : int { kNone = 0, kCrc8 = 1, kXor8 = 2, kSum8 = 3 };

// Alive counter and checksum of a message (both optional).
struct Protection {
  int counter = -1;          // signal index of the alive counter
  int counter_modulo = 16;
  int checksum = -1;         // signal index of the checksum (one whole byte)
  int checksum_byte = -1;    // its byte in the payload
  Checksum algo = Checksum::kNone;
  uint8_t poly = 0x1D, init = 0xFF, xorout = 0xFF;
  // bytes fed to the checksum before the payload, by counter parity (e.g. the frame id, or an
  // AUTOSAR data id); equal when the prefix does not alternate
  std::array<std::vector<uint8_t>, 2> prefix;
  std::array<uint8_t, 256> table{};  // CRC table (derived)
};

struct MessagePlan {
  std::string name;
  uint32_t id = 0;
  bool extended = false;
  bool fd = false;          // a CAN FD message (refused in a classic frame)
  bool send_fd = false;     // sent as an FD frame (the message's or the bus's choice)
  bool brs = false;
  int length = 8;
  std::vector<SignalPlan> signals;   // payload signals first, then counter/checksum
  int n_payload = 0;                 // signals that are payload values (not counter/checksum)
  std::vector<int> payload;          // their indices, in payload order
  int mux_selector = -1;             // signal index of the multiplexer (-1: none)
  Protection prot;
  std::array<uint8_t, kMaxData> used{};  // bits owned by a signal
};

void compile_message(MessagePlan& m);  // derive bit positions, tables, the used mask

// Bit-level field access.
uint64_t get_raw_bits(const SignalPlan& s, const uint8_t* payload);
void put_raw_bits(const SignalPlan& s, uint64_t raw, uint8_t* payload);

// Physical value -> raw (Python BenchCodec._raw_for / the emulator's encoder); returns the raw
// and whether it was clamped (or NaN mapped to 0 with nan_to_zero).
int64_t value_to_raw(const SignalPlan& s, double value, bool* clamped);
double raw_to_value(const SignalPlan& s, uint64_t raw_bits);

uint8_t checksum(const MessagePlan& m, const uint8_t* payload, int counter);
// Fill counter and checksum of a payload.
void seal(const MessagePlan& m, uint8_t* payload, int counter);
// Encode payload values (physical, payload order) into a zeroed payload; returns the number
// of clamped values (NaN counts as clamped and becomes 0).
int encode_values(const MessagePlan& m, const double* values, uint8_t* payload,
                  std::string* first_clamped);

// Checks before the counter: returns kNone and the payload values (payload order; NaN for a
// multiplexed signal not present) and the counter raw (a counter at or above its modulo is
// out of range).
Reject check_frame(const MessagePlan& m, const Frame& f, double* values, int* counter);
// The multiplexer's raw value in a payload (-1: the message has none).
int64_t mux_selector_value(const MessagePlan& m, const uint8_t* payload);

// The host's send schedule: one token bucket per message (ieds_bench_bridge/can/schedule.py).
class TxSchedule {
 public:
  static constexpr double kBurstFrames = 2.0;
  static constexpr double kBackstopMargin = 1.2;
  static constexpr double kMinGapCycles = 0.5;
  static constexpr double kEps = 1e-9;

  void add(double cycle_s);  // one message more (index = order of add)
  int size() const { return static_cast<int>(cycle_.size()); }
  bool due(int i, double now_s);                 // backstop due: marks it sent
  bool event(int i, double now_s, bool force);   // event: send now?
  double next_due_s(int i) const;                // NaN before the first frame
  double cycle_s(int i) const { return cycle_[i]; }
  uint64_t event_sent(int i) const { return event_sent_[i]; }
  uint64_t event_deferred(int i) const { return event_deferred_[i]; }
  uint64_t cyclic_sent(int i) const { return cyclic_sent_[i]; }

 private:
  double refill(int i, double now_s);
  void spend(int i, double now_s);
  std::vector<double> cycle_, tokens_, tokens_at_, last_sent_;
  std::vector<bool> has_tokens_at_, has_last_;
  std::vector<uint64_t> event_sent_, event_deferred_, cyclic_sent_;
  double backstop_at_ = kBurstFrames + kBackstopMargin;
  double capacity_ = kBurstFrames + kBackstopMargin + 1.0;
};

}  // namespace canio
