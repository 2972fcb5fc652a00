// The endpoint's ROS direct path (rosdirect.hpp): /ieds/command taken in the middleware's
// callback, /ieds/state built per state set and published from the engine's thread.
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>

#include "endpoint.hpp"

namespace canio {

namespace {
constexpr double kTwoPi = 6.283185307179586;  // 2 * math.pi
constexpr size_t kMaxReport = 100000;  // samples kept between two reads of the owner
constexpr size_t kMaxForwarded = 4096;
constexpr size_t kMaxBuilt = 4096;
constexpr double kNan = std::numeric_limits<double>::quiet_NaN();

void* alloc_fn(size_t n, void*) { return std::malloc(n); }
void dealloc_fn(void* p, void*) { std::free(p); }
void* realloc_fn(void* p, size_t n, void*) { return std::realloc(p, n); }
void* zalloc_fn(size_t n, size_t s, void*) { return std::calloc(n, s); }
const RcutilsAllocator kAllocator{alloc_fn, dealloc_fn, realloc_fn, zalloc_fn, nullptr};

template <typename T>
void push_bounded(std::vector<T>* v, T x) {
  if (v->size() < kMaxReport) v->push_back(std::move(x));
}
}  // namespace

void Endpoint::ros_set_api(uintptr_t take, uintptr_t publish, uintptr_t set_callback) {
  rcl_take_ = reinterpret_cast<RclTakeSerialized>(take);
  rcl_publish_ = reinterpret_cast<RclPublishSerialized>(publish);
  rcl_set_cb_ = reinterpret_cast<RclSetOnNewMessage>(set_callback);
}

void Endpoint::ros_set_state(StatePlan plan, uintptr_t publisher) {
  std::lock_guard<std::mutex> lk(rx_mu_);
  for (const auto& s : plan.slots)
    if (s.offset < 0 || s.offset + 8 > static_cast<int>(plan.tmpl.size()))
      throw std::invalid_argument("state slot at byte " + std::to_string(s.offset) +
                                  " outside the message of " + std::to_string(plan.tmpl.size()));
  if (plan.stamp_offset < 0 || plan.stamp_offset + 8 > static_cast<int>(plan.tmpl.size()))
    throw std::invalid_argument("state stamp outside the message");
  for (const auto& a : plan.angles)
    if (a.msg < 0 || a.msg >= static_cast<int>(plan_.size()) || a.angle_idx < 0 ||
        a.angle_idx >= n_values_ || a.speed_idx >= n_values_)
      throw std::invalid_argument("angle of the state plan outside the messages");
  state_plan_ = std::move(plan);
  unwrapped_.assign(state_plan_.angles.size(), Unwrapped{});
  state_pub_ = reinterpret_cast<const void*>(publisher);
  smooth_last_ = INT64_MIN;
  have_state_plan_ = true;
}

void Endpoint::ros_set_command(CommandPlan plan, uintptr_t subscription) {
  const void* sub = nullptr;
  {
    std::lock_guard<std::mutex> ck(cmd_mu_);
    if (plan.pos_offset < 0 ||
        plan.pos_offset + 8 * plan.n_pos > static_cast<int>(plan.tmpl.size()) ||
        plan.i_torque < 0 || plan.i_torque >= plan.n_pos)
      throw std::invalid_argument("command plan: positions outside the message");
    for (int h : plan.i_harmonic)
      if (plan.has_harmonic && (h < 0 || h >= plan.n_pos))
        throw std::invalid_argument("command plan: harmonic voltage outside the positions");
    if (plan.signals.size() != plan.event_msgs.size())
      throw std::invalid_argument("command plan: one signal list per command message");
    std::lock_guard<std::mutex> lk(tx_mu_);
    std::vector<int> slots(plan_.size(), -1);
    for (size_t k = 0; k < plan.event_msgs.size(); ++k) {
      int msg = plan.event_msgs[k];
      if (msg < 0 || msg >= static_cast<int>(plan_.size()) || sched_of_[msg] < 0)
        throw std::invalid_argument("command plan: message index " + std::to_string(msg) +
                                    " is not a message this endpoint sends");
      for (auto [pos, src] : plan.signals[k])
        if (pos < 0 || pos >= plan_[msg].n_payload || src < 0 || src > 4)
          throw std::invalid_argument("command plan: signal of " + plan_[msg].name);
      slots[msg] = static_cast<int>(k);
    }
    cmd_slot_ = std::move(slots);
    cmd_plan_ = std::move(plan);
    have_cmd_plan_ = true;
    cmd_sub_ = sub = reinterpret_cast<const void*>(subscription);
  }
  if (sub && rcl_set_cb_ && rcl_take_) {
    if (rcl_set_cb_(sub, &Endpoint::on_new_command, this) != kRclOk)
      throw std::runtime_error("rcl_subscription_set_on_new_message_callback failed");
  }
}

void Endpoint::ros_enable(bool states, bool commands) {
  states_on_.store(states);
  commands_on_.store(commands);
}

void Endpoint::ros_detach() {
  const void* sub;
  {
    std::lock_guard<std::mutex> ck(cmd_mu_);
    sub = cmd_sub_;
  }
  // the middleware holds its lock while it calls back: an unregistered callback is not running
  if (sub && rcl_set_cb_) rcl_set_cb_(sub, nullptr, nullptr);
  {
    std::lock_guard<std::mutex> ck(cmd_mu_);
    cmd_sub_ = nullptr;  // a callback still running takes nothing more
  }
  states_on_.store(false);
  commands_on_.store(false);
  while (in_callback_.load() > 0) std::this_thread::yield();  // whatever the middleware does
  std::lock_guard<std::mutex> lk(rx_mu_);
  state_pub_ = nullptr;
}

void Endpoint::set_wake(const std::vector<int>& msgs, int every_sets) {
  std::lock_guard<std::mutex> lk(rx_mu_);
  wake_msg_.assign(plan_.size(), false);
  for (int m : msgs) wake_msg_.at(m) = true;
  wake_every_ = std::max(1, every_sets);
}

void Endpoint::set_record_stamps(bool on) {
  std::lock_guard<std::mutex> ck(cmd_mu_);
  record_stamps_ = on;
}

// ---- commands -----------------------------------------------------------------------------

void Endpoint::on_new_command(const void* user, size_t) {
  auto* e = static_cast<Endpoint*>(const_cast<void*>(user));
  e->in_callback_.fetch_add(1);
  e->take_dds_commands();
  e->in_callback_.fetch_sub(1);
}

void Endpoint::take_dds_commands() {
  // the middleware's thread (or the owner's, as the callback is registered)
  SerializedMessage sm{nullptr, 0, 0, kAllocator};
  while (true) {
    std::array<double, 5> v{};
    int64_t stamp = 0, t0 = 0;
    bool forward = false;
    std::string raw;
    {
      std::lock_guard<std::mutex> ck(cmd_mu_);
      if (!cmd_sub_ || !rcl_take_) break;
      sm.buffer_length = 0;
      int32_t rc = rcl_take_(cmd_sub_, &sm, nullptr, nullptr);
      if (rc == kRclSubscriptionTakeFailed) break;
      if (rc != kRclOk) {
        ++take_errors_;
        break;
      }
      t0 = monotonic_ns();  // the receipt (handed over with the command)
      const CommandPlan& p = cmd_plan_;
      const uint8_t* d = sm.buffer;
      size_t n = sm.buffer_length;
      forward = !commands_on_.load() || n < p.tmpl.size();
      for (size_t k = 0; !forward && k < p.spans.size(); ++k) {
        auto [a, b] = p.spans[k];
        forward = std::memcmp(d + a, p.tmpl.data() + a, b - a) != 0;
      }
      if (!forward) {
        int32_t sec;
        uint32_t nsec;
        std::memcpy(&sec, d + p.stamp_offset, 4);
        std::memcpy(&nsec, d + p.stamp_offset + 4, 4);
        stamp = static_cast<int64_t>(sec) * 1000000000 + nsec;
        auto pos = [&](int i) {
          double x;
          std::memcpy(&x, d + p.pos_offset + 8 * i, 8);
          return x;
        };
        v[0] = pos(p.i_torque);
        for (int k = 0; k < 4; ++k) v[1 + k] = p.has_harmonic ? pos(p.i_harmonic[k]) : 0.0;
        // what the safety core would refuse (NaN, inf) or clamp (and report): its decision
        forward = !(std::fabs(v[0]) <= p.torque_limit);
        for (int k = 1; k < 5; ++k) forward = forward || !(std::fabs(v[k]) <= p.harmonic_limit);
      }
      if (forward) {
        ++report_.forwarded;
        if (forwarded_.size() < kMaxForwarded)
          forwarded_.emplace_back(t0, std::string(reinterpret_cast<const char*>(d), n));
      }
    }
    if (forward) {
      wake_owner();
      continue;
    }
    apply_command(v, t0, stamp, false);
  }
  if (sm.buffer) std::free(sm.buffer);
}

int Endpoint::apply_command(const std::array<double, 5>& v, int64_t rx_ns, int64_t stamp_ns,
                            bool owner, int64_t send_ns) {
  std::vector<int> msgs;
  bool open;
  {
    std::lock_guard<std::mutex> ck(cmd_mu_);
    if (!have_cmd_plan_) return 0;
    uint64_t epoch;
    {
      std::lock_guard<std::mutex> lk(tx_mu_);
      if (rx_ns < cmd_rx_ns_) return 0;  // a newer one is on the bus already
      cmd_rx_ns_ = rx_ns;
      // the window at the command's receipt: past the deadline (or feedback lost) it is shut
      // for good -- the core's watchdog trips before it takes a command
      open = live_at(rx_ns);
      epoch = epoch_;
      if (open) {  // the core's rule: a command that came while armed goes out
        cmd_valid_ = true;
        cmd_epoch_ = epoch_;
        cmd_vals_ = v;
        cmd_deadline_ns_ = rx_ns + cmd_plan_.watchdog_ns;
        deadline_ns_ = std::max(deadline_ns_, cmd_deadline_ns_);
        for (int msg : cmd_plan_.event_msgs) refresh_live(msg);
      }
    }
    CommandReport& r = report_;
    if (!owner) {
      ++r.taken;
      if (!open) ++r.disarmed;
      if (last_taken_rx_ns_ >= 0) push_bounded(&r.gaps_ns, rx_ns - last_taken_rx_ns_);
      last_taken_rx_ns_ = rx_ns;
      if (record_stamps_ && open)
        push_bounded(&r.stamps, std::make_pair(static_cast<int64_t>(std::nearbyint(v[0] * 100)),
                                               stamp_ns));
    }
    r.have_last = true;
    r.last = v;
    r.last_rx_ns = rx_ns;
    r.last_stamp_ns = stamp_ns;
    r.last_epoch = epoch;
    r.last_armed = open;
    msgs = cmd_plan_.event_msgs;
  }
  // the command's frames go out at once, armed or not (then with the safe content), as the
  // owner's path sends them
  int sent = events(msgs, send_ns >= 0 ? send_ns : monotonic_ns());
  if (!owner && open && sent > 0) {
    std::lock_guard<std::mutex> ck(cmd_mu_);
    push_bounded(&report_.latency_ns, monotonic_ns() - rx_ns);
  }
  return sent;
}

// tx_mu_ held: the live bytes of `msg` from the owner's values, the command laid over them
// while it belongs to the current arming
void Endpoint::refresh_live(int msg) {
  Content& c = content_[msg];
  if (!c.have || c.live_vals.empty()) return;
  const MessagePlan& m = plan_[msg];
  int slot = have_cmd_plan_ && msg < static_cast<int>(cmd_slot_.size()) ? cmd_slot_[msg] : -1;
  if (slot < 0 || !cmd_valid_ || cmd_epoch_ != epoch_) {
    encode_values(m, c.live_vals.data(), c.live.data(), nullptr);
    return;
  }
  std::vector<double> vals = c.live_vals;
  for (auto [pos, src] : cmd_plan_.signals[slot]) vals[pos] = cmd_vals_[src];
  encode_values(m, vals.data(), c.live.data(), nullptr);
}

CommandReport Endpoint::take_commands() {
  std::lock_guard<std::mutex> ck(cmd_mu_);
  CommandReport out = report_;
  report_.taken = report_.disarmed = report_.forwarded = 0;
  report_.have_last = false;
  report_.gaps_ns.clear();
  report_.latency_ns.clear();
  report_.stamps.clear();
  return out;
}

std::vector<std::pair<int64_t, std::string>> Endpoint::take_forwarded() {
  std::lock_guard<std::mutex> ck(cmd_mu_);
  std::vector<std::pair<int64_t, std::string>> out;
  out.swap(forwarded_);
  return out;
}

std::vector<int64_t> Endpoint::rx_times() {
  std::vector<int64_t> out(plan_.size());
  for (size_t i = 0; i < plan_.size(); ++i) out[i] = rx_ns_[i].load(std::memory_order_relaxed);
  return out;
}

size_t Endpoint::take_sets_compact(const std::vector<int>& pick, const std::vector<int>& watch,
                                   std::vector<SetRecord>* briefs, std::vector<double>* picked,
                                   SetRecord* merged, std::vector<SetRecord>* watched) {
  std::deque<SetRecord> recs;
  {
    std::lock_guard<std::mutex> lk(rx_mu_);
    recs.swap(records_);
  }
  briefs->clear();
  picked->clear();
  watched->clear();
  if (recs.empty()) return 0;
  picked->reserve(recs.size() * pick.size());
  std::vector<uint32_t> updates(recs.front().updates.size(), 0);
  for (size_t r = 0; r < recs.size(); ++r) {
    SetRecord& rec = recs[r];
    SetRecord b;
    b.seq = rec.seq;
    b.complete = rec.complete;
    b.seen_mask = rec.seen_mask;
    b.mono_ns = rec.mono_ns;
    b.wall_s = rec.wall_s;
    b.periods = rec.periods;
    b.stamp_ns = rec.stamp_ns;
    briefs->push_back(std::move(b));
    for (int i : pick) picked->push_back(i >= 0 ? rec.values[i] : kNan);
    for (size_t m = 0; m < updates.size(); ++m) updates[m] += rec.updates[m];
    if (r + 1 < recs.size())
      for (int m : watch)
        if (rec.updates[m]) {
          watched->push_back(rec);
          break;
        }
  }
  *merged = std::move(recs.back());
  merged->updates = std::move(updates);
  return recs.size();
}

// ---- states -------------------------------------------------------------------------------

// rx_mu_ held
void Endpoint::update_angles(int msg, int64_t mono_ns) {
  const auto& angles = state_plan_.angles;
  for (size_t k = 0; k < angles.size(); ++k) {
    if (angles[k].msg != msg) continue;
    double wrapped = values_[angles[k].angle_idx];
    double w = angles[k].speed_idx >= 0 ? values_[angles[k].speed_idx] : 0.0;
    if (std::isnan(w)) w = 0.0;
    double t = static_cast<double>(mono_ns) / 1e9;
    Unwrapped& u = unwrapped_[k];
    if (!u.have) {
      u.angle = wrapped;
      u.have = true;
    } else {  // the revolution the measured speed predicts (round half to even, as Python)
      double predicted = u.angle + 0.5 * (w + u.speed) * (t - u.t_s);
      u.angle = wrapped + kTwoPi * std::nearbyint((predicted - wrapped) / kTwoPi);
    }
    u.t_s = t;
    u.speed = w;
  }
}

// rx_mu_ held
double Endpoint::source_value(const Source& s) const {
  switch (s.kind) {
    case kSrcValue:
      return values_[s.idx];
    case kSrcAngle:
      return unwrapped_[s.idx].have ? unwrapped_[s.idx].angle : kNan;
    case kSrcScaled:
      return s.factor * values_[s.idx];
    default:
      return kNan;
  }
}

// rx_mu_ held
void Endpoint::build_state(int64_t stamp_ns, std::vector<uint8_t>* out) const {
  const StatePlan& p = state_plan_;
  out->assign(p.tmpl.begin(), p.tmpl.end());
  uint8_t* d = out->data();
  int64_t sec = stamp_ns / 1000000000, nsec = stamp_ns % 1000000000;
  if (nsec < 0) {
    nsec += 1000000000;
    --sec;
  }
  int32_t s32 = static_cast<int32_t>(sec);
  uint32_t n32 = static_cast<uint32_t>(nsec);
  std::memcpy(d + p.stamp_offset, &s32, 4);
  std::memcpy(d + p.stamp_offset + 4, &n32, 4);
  for (const StateSlot& s : p.slots) {
    double x;
    if (s.cond == kCondRx)
      x = source_value(rx_ns_[s.cond_msg].load(std::memory_order_relaxed) >= 0 ? s.a : s.b);
    else if (s.cond == kCondNan)
      x = source_value(std::isnan(source_value(s.cond_src)) ? s.b : s.a);
    else
      x = source_value(s.a);
    std::memcpy(d + s.offset, &x, 8);
  }
}

// rx_mu_ held: the StampSmoother's rule (ieds_bench_bridge.stamps)
int64_t Endpoint::smooth_stamp(int64_t host_ns, int periods) {
  const StatePlan& p = state_plan_;
  int64_t stamp;
  if (smooth_last_ == INT64_MIN) {
    stamp = host_ns;
  } else {
    int64_t expected = smooth_last_ + std::max(1, periods) * p.period_ns;
    int64_t err = host_ns - expected;
    if (std::llabs(err) > p.resync_ns)
      stamp = host_ns;
    else if (err <= 0)
      stamp = host_ns;
    else
      stamp = expected + static_cast<int64_t>(p.alpha * static_cast<double>(err));
    stamp = std::max(stamp, smooth_last_ + 1);
  }
  smooth_last_ = stamp;
  return stamp;
}

std::vector<uint8_t> Endpoint::state_bytes(int64_t stamp_ns) {
  std::lock_guard<std::mutex> lk(rx_mu_);
  if (!have_state_plan_) throw std::logic_error("no state plan (ros_set_state)");
  std::vector<uint8_t> out;
  build_state(stamp_ns, &out);
  return out;
}

void Endpoint::publish_pending() {
  std::vector<std::vector<uint8_t>> todo;
  const void* pub;
  {
    std::lock_guard<std::mutex> lk(rx_mu_);
    if (pending_states_.empty()) return;
    todo.swap(pending_states_);
    pub = state_pub_;
  }
  for (auto& b : todo) {
    if (pub && rcl_publish_) {
      SerializedMessage sm{b.data(), b.size(), b.capacity(), kAllocator};
      if (rcl_publish_(pub, &sm, nullptr) == kRclOk)
        ++states_published_;
      else
        ++publish_errors_;
    } else {
      ++states_published_;
    }
  }
  std::lock_guard<std::mutex> lk(rx_mu_);
  for (auto& b : todo) {
    if (!pub && built_states_.size() < kMaxBuilt) built_states_.push_back(b);
    spare_states_.push_back(std::move(b));
  }
}

std::vector<std::vector<uint8_t>> Endpoint::take_built_states() {
  std::lock_guard<std::mutex> lk(rx_mu_);
  std::vector<std::vector<uint8_t>> out;
  out.swap(built_states_);
  return out;
}

}  // namespace canio
