// Bit layouts, conversions, protection and the send schedule (canio.hpp).
#include <cfenv>
#include <cmath>
#include <cstring>
#include <ctime>
#include <limits>

#include "canio.hpp"

namespace canio {

int64_t monotonic_ns() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<int64_t>(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}

double wall_s() {
  timespec ts;
  clock_gettime(CLOCK_REALTIME, &ts);
  return static_cast<double>(ts.tv_sec) + ts.tv_nsec * 1e-9;
}

const char* reject_name(Reject r) {
  switch (r) {
    case Reject::kUnknownId: return "unknown_id";
    case Reject::kWrongFormat: return "wrong_format";
    case Reject::kWrongLength: return "wrong_length";
    case Reject::kBadCrc: return "bad_crc";
    case Reject::kReservedBits: return "reserved_bits";
    case Reject::kUndecodable: return "undecodable";
    case Reject::kOutOfRange: return "out_of_range";
    case Reject::kRepeatedCounter: return "repeated_counter";
    case Reject::kStaleCounter: return "stale_counter";
    default: return "none";
  }
}

void compile_message(MessagePlan& m) {
  m.used.fill(0);
  for (auto& s : m.signals) {
    s.bits.clear();
    for (int i = 0; i < s.length; ++i) {
      int p = s.shift + i;
      // Intel: bit p of the little-endian payload integer; Motorola: bit p of the big-endian
      int byte = s.big_endian ? (m.length - 1 - p / 8) : p / 8;
      int bit = p % 8;
      s.bits.push_back(static_cast<uint16_t>(byte * 8 + bit));
      m.used[byte] |= static_cast<uint8_t>(1u << bit);
    }
  }
  auto& pr = m.prot;
  for (int b = 0; b < 256; ++b) {
    uint8_t crc = static_cast<uint8_t>(b);
    for (int k = 0; k < 8; ++k)
      crc = (crc & 0x80) ? static_cast<uint8_t>((crc << 1) ^ pr.poly)
                         : static_cast<uint8_t>(crc << 1);
    pr.table[b] = crc;
  }
  m.payload.clear();
  for (int i = 0; i < static_cast<int>(m.signals.size()); ++i)
    if (i != pr.counter && i != pr.checksum) m.payload.push_back(i);
  m.n_payload = static_cast<int>(m.payload.size());
}

uint64_t get_raw_bits(const SignalPlan& s, const uint8_t* payload) {
  uint64_t raw = 0;
  for (int i = 0; i < s.length; ++i) {
    uint16_t b = s.bits[i];
    if (payload[b >> 3] & (1u << (b & 7))) raw |= (uint64_t{1} << i);
  }
  return raw;
}

void put_raw_bits(const SignalPlan& s, uint64_t raw, uint8_t* payload) {
  for (int i = 0; i < s.length; ++i) {
    uint16_t b = s.bits[i];
    uint8_t bit = static_cast<uint8_t>(1u << (b & 7));
    if ((raw >> i) & 1u)
      payload[b >> 3] |= bit;
    else
      payload[b >> 3] &= static_cast<uint8_t>(~bit);
  }
}

// Python's round(): nearest, ties to even (the default FE_TONEAREST mode of nearbyint).
static inline double round_even(double x) { return std::nearbyint(x); }

int64_t value_to_raw(const SignalPlan& s, double value, bool* clamped) {
  *clamped = false;
  if (!std::isfinite(value)) {
    value = 0.0;
    *clamped = true;
  }
  if (s.float_bits == 32) {
    float f = static_cast<float>((value - s.offset) / s.scale);
    uint32_t u;
    std::memcpy(&u, &f, 4);
    return static_cast<int64_t>(u);
  }
  if (s.float_bits == 64) {
    double d = (value - s.offset) / s.scale;
    int64_t u;
    std::memcpy(&u, &d, 8);
    return u;
  }
  if (s.wraps) {
    double span = static_cast<double>(s.raw_max - s.raw_min + 1) * s.scale;
    double v = std::fmod(value - s.minimum, span);
    if (v < 0.0) v += span;
    int64_t raw = static_cast<int64_t>(round_even(v / s.scale)) + s.raw_min;
    return raw > s.raw_max ? s.raw_min : raw;
  }
  double r = round_even((value - s.offset) / s.scale);
  if (r < static_cast<double>(s.raw_min)) {
    *clamped = true;
    return s.raw_min;
  }
  if (r > static_cast<double>(s.raw_max)) {
    *clamped = true;
    return s.raw_max;
  }
  return static_cast<int64_t>(r);
}

static inline int64_t sign_extend(const SignalPlan& s, uint64_t raw) {
  if (!s.is_signed || s.length >= 64) return static_cast<int64_t>(raw);
  uint64_t sign = uint64_t{1} << (s.length - 1);
  return static_cast<int64_t>((raw ^ sign) - sign);
}

double raw_to_value(const SignalPlan& s, uint64_t raw_bits) {
  if (s.float_bits == 32) {
    uint32_t u = static_cast<uint32_t>(raw_bits);
    float f;
    std::memcpy(&f, &u, 4);
    return static_cast<double>(f) * s.scale + s.offset;
  }
  if (s.float_bits == 64) {
    double d;
    std::memcpy(&d, &raw_bits, 8);
    return d * s.scale + s.offset;
  }
  return static_cast<double>(sign_extend(s, raw_bits)) * s.scale + s.offset;
}

uint8_t checksum(const MessagePlan& m, const uint8_t* payload, int counter) {
  const Protection& p = m.prot;
  uint8_t c = p.init;
  auto feed = [&](uint8_t b) {
    switch (p.algo) {
      case Checksum::kCrc8: c = p.table[c ^ b]; break;
      case Checksum::kXor8: c ^= b; break;
      case Checksum::kSum8: c = static_cast<uint8_t>(c + b); break;
      default: break;
    }
  };
  for (uint8_t b : p.prefix[counter & 1]) feed(b);
  for (int i = 0; i < m.length; ++i)
    if (i != p.checksum_byte) feed(payload[i]);
  return static_cast<uint8_t>(c ^ p.xorout);
}

void seal(const MessagePlan& m, uint8_t* payload, int counter) {
  const Protection& p = m.prot;
  if (p.counter >= 0)
    put_raw_bits(m.signals[p.counter], static_cast<uint64_t>(counter), payload);
  if (p.checksum >= 0 && p.algo != Checksum::kNone)
    payload[p.checksum_byte] = checksum(m, payload, counter);
}

int encode_values(const MessagePlan& m, const double* values, uint8_t* payload,
                  std::string* first_clamped) {
  int clamps = 0;
  int64_t selector = -1;
  if (m.mux_selector >= 0) {
    for (int k = 0; k < m.n_payload; ++k)
      if (m.payload[k] == m.mux_selector) {
        bool c;
        selector = value_to_raw(m.signals[m.mux_selector], values[k], &c);
      }
  }
  for (int k = 0; k < m.n_payload; ++k) {
    const SignalPlan& s = m.signals[m.payload[k]];
    if (s.mux_value >= 0 && s.mux_value != selector) continue;
    bool clamped;
    int64_t raw = value_to_raw(s, values[k], &clamped);
    if (clamped) {
      if (!clamps && first_clamped) *first_clamped = s.name;
      ++clamps;
    }
    put_raw_bits(s, static_cast<uint64_t>(raw), payload);
  }
  return clamps;
}

Reject check_frame(const MessagePlan& m, const Frame& f, double* values, int* counter) {
  bool is_fd = f.flags & kFd;
  if (m.fd && !is_fd) return Reject::kWrongFormat;
  if (f.len != m.length) return Reject::kWrongLength;
  const uint8_t* d = f.data.data();
  const Protection& p = m.prot;
  int ctr = p.counter >= 0 ? static_cast<int>(get_raw_bits(m.signals[p.counter], d)) : 0;
  if (p.checksum >= 0 && p.algo != Checksum::kNone && d[p.checksum_byte] != checksum(m, d, ctr))
    return Reject::kBadCrc;
  for (int i = 0; i < m.length; ++i)
    if (d[i] & static_cast<uint8_t>(~m.used[i])) return Reject::kReservedBits;
  int64_t selector = mux_selector_value(m, d);
  for (int k = 0; k < m.n_payload; ++k) {
    const SignalPlan& s = m.signals[m.payload[k]];
    if (s.mux_value >= 0 && s.mux_value != selector) {
      values[k] = std::numeric_limits<double>::quiet_NaN();
      continue;
    }
    uint64_t bits = get_raw_bits(s, d);
    if (s.check_range && s.float_bits == 0) {
      int64_t raw = sign_extend(s, bits);
      if (raw < s.raw_min || raw > s.raw_max) return Reject::kOutOfRange;
    }
    values[k] = raw_to_value(s, bits);
  }
  // an alive counter that cannot count this value (E2E profile 1: 0..14, 15 is invalid)
  if (p.counter >= 0 && ctr >= p.counter_modulo) return Reject::kOutOfRange;
  *counter = ctr;
  return Reject::kNone;
}

int64_t mux_selector_value(const MessagePlan& m, const uint8_t* payload) {
  if (m.mux_selector < 0) return -1;
  const SignalPlan& s = m.signals[m.mux_selector];
  return sign_extend(s, get_raw_bits(s, payload));
}

// ---- schedule ----------------------------------------------------------------------------

void TxSchedule::add(double cycle_s) {
  cycle_.push_back(cycle_s);
  tokens_.push_back(backstop_at_);
  tokens_at_.push_back(0.0);
  last_sent_.push_back(0.0);
  has_tokens_at_.push_back(false);
  has_last_.push_back(false);
  event_sent_.push_back(0);
  event_deferred_.push_back(0);
  cyclic_sent_.push_back(0);
}

double TxSchedule::refill(int i, double now_s) {
  double tokens = tokens_[i];
  if (has_tokens_at_[i] && now_s > tokens_at_[i]) {
    tokens = std::min(capacity_, tokens + (now_s - tokens_at_[i]) / cycle_[i]);
  }
  tokens_at_[i] = has_tokens_at_[i] ? std::max(now_s, tokens_at_[i]) : now_s;
  has_tokens_at_[i] = true;
  tokens_[i] = tokens;
  return tokens;
}

void TxSchedule::spend(int i, double now_s) {
  tokens_[i] = std::max(0.0, refill(i, now_s) - 1.0);
  last_sent_[i] = now_s;
  has_last_[i] = true;
}

double TxSchedule::next_due_s(int i) const {
  if (!has_last_[i] || !has_tokens_at_[i]) return std::numeric_limits<double>::quiet_NaN();
  double full_s = tokens_at_[i] + std::max(0.0, backstop_at_ - tokens_[i]) * cycle_[i];
  return std::max(full_s, last_sent_[i] + kMinGapCycles * cycle_[i]);
}

bool TxSchedule::due(int i, double now_s) {
  double due_s = next_due_s(i);
  if (!std::isnan(due_s) && now_s + kEps < due_s) return false;
  spend(i, now_s);
  ++cyclic_sent_[i];
  return true;
}

bool TxSchedule::event(int i, double now_s, bool force) {
  double tokens = refill(i, now_s);
  if (force) {
    spend(i, now_s);
    tokens_[i] = backstop_at_ - 1.0;
    ++event_sent_[i];
    return true;
  }
  if (tokens >= 1.0 - kEps) {
    spend(i, now_s);
    ++event_sent_[i];
    return true;
  }
  ++event_deferred_[i];
  return false;
}

}  // namespace canio
