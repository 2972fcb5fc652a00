// The endpoint (endpoint.hpp).
#include "endpoint.hpp"

#include <pthread.h>
#include <sched.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

namespace canio {

namespace {
constexpr size_t kMaxRecords = 256;
constexpr size_t kMaxEvents = 1024;
constexpr size_t kMaxRxItems = 65536;
}  // namespace

Endpoint::Endpoint(std::vector<MessagePlan> plan, int max_counter_delta)
    : plan_(std::move(plan)), max_delta_(max_counter_delta), rx_ns_(plan_.size()) {
  size_t n = plan_.size();
  for (auto& m : plan_) compile_message(m);
  offsets_.resize(n);
  for (size_t i = 0; i < n; ++i) {
    offsets_[i] = n_values_;
    n_values_ += plan_[i].n_payload;
  }
  values_.assign(n_values_, std::numeric_limits<double>::quiet_NaN());
  for (auto& a : rx_ns_) a.store(-1);
  rx_wall_.assign(n, 0.0);
  updates_.assign(n, 0);
  rx_.assign(n, false);
  rx_counter_.assign(n, -1);
  set_pos_.assign(n, -1);
  sched_of_.assign(n, -1);
  content_.resize(n);
  tx_counter_.assign(n, 0);
  last_sealed_.resize(n);
  has_last_sealed_.assign(n, false);
  silent_.assign(n, false);
  stats_.resize(n);
  wake_msg_.assign(n, false);
}

Endpoint::~Endpoint() {
  ros_detach();
  stop();
  if (log_) log_->stop();
  if (tr_) tr_->close();
}

void Endpoint::attach(std::unique_ptr<Transport> t) { tr_ = std::move(t); }

void Endpoint::open_log(const std::string& path) { log_ = std::make_unique<CanLog>(path); }

void Endpoint::set_rx(const std::vector<int>& msgs) {
  std::lock_guard<std::mutex> lk(rx_mu_);
  rx_.assign(plan_.size(), false);
  for (int m : msgs) rx_.at(m) = true;
}

void Endpoint::set_cyclic(const std::vector<int>& msgs, const std::vector<double>& cycles_s) {
  std::lock_guard<std::mutex> lk(tx_mu_);
  sched_ = TxSchedule();
  cyclic_.clear();
  sched_of_.assign(plan_.size(), -1);
  for (size_t k = 0; k < msgs.size(); ++k) {
    sched_of_.at(msgs[k]) = static_cast<int>(cyclic_.size());
    cyclic_.push_back(msgs[k]);
    sched_.add(cycles_s.at(k));
  }
}

void Endpoint::set_state_set(const std::vector<int>& members, int reference) {
  std::lock_guard<std::mutex> lk(rx_mu_);
  set_pos_.assign(plan_.size(), -1);
  for (size_t k = 0; k < members.size(); ++k) set_pos_.at(members[k]) = static_cast<int>(k);
  n_members_ = static_cast<int>(members.size());
  set_ref_ = reference;
  seen_ = 0;
}

void Endpoint::set_guard(const std::vector<int>& msgs, const std::vector<int64_t>& limits_ns) {
  std::lock_guard<std::mutex> lk(tx_mu_);
  guard_.clear();
  for (size_t k = 0; k < msgs.size(); ++k) guard_.emplace_back(msgs[k], limits_ns.at(k));
}

void Endpoint::set_trigger(uintptr_t fn, uintptr_t arg) {
  std::lock_guard<std::mutex> lk(rx_mu_);
  trigger_fn_ = reinterpret_cast<int (*)(void*)>(fn);
  trigger_arg_ = reinterpret_cast<void*>(arg);
}

void Endpoint::reset_rx() {
  std::lock_guard<std::mutex> lk(rx_mu_);
  std::fill(rx_counter_.begin(), rx_counter_.end(), -1);
  ref_counter_ = -1;
}

void Endpoint::reset_tx() {
  std::lock_guard<std::mutex> lk(tx_mu_);
  std::fill(tx_counter_.begin(), tx_counter_.end(), 0);
  std::fill(has_last_sealed_.begin(), has_last_sealed_.end(), false);
}

int Endpoint::set_content(int msg, const std::vector<double>& live,
                          const std::vector<double>& safe, std::string* clamped) {
  const MessagePlan& m = plan_.at(msg);
  if (static_cast<int>(live.size()) != m.n_payload || static_cast<int>(safe.size()) != m.n_payload)
    throw std::invalid_argument("set_content " + m.name + ": " + std::to_string(m.n_payload) +
                                " payload values expected");
  Content c;
  c.have = true;
  c.live_vals = live;
  int n = encode_values(m, live.data(), c.live.data(), clamped);
  n += encode_values(m, safe.data(), c.safe.data(), n ? nullptr : clamped);
  std::lock_guard<std::mutex> lk(tx_mu_);
  content_[msg] = std::move(c);
  stats_[msg].clamped += n;
  refresh_live(msg);  // a command the engine applied in this arming stays on top
  return n;
}

void Endpoint::set_window(uint64_t epoch, bool armed, int64_t deadline_ns) {
  std::lock_guard<std::mutex> lk(tx_mu_);
  bool changed = epoch != epoch_ || armed != armed_;
  epoch_ = epoch;
  armed_ = armed;
  // the owner's deadline comes from the commands it has read; one the engine applied since is
  // newer (ROS direct): the later deadline of the same arming holds
  if (!armed) cmd_valid_ = false;  // disarmed: the engine's command is gone for good
  bool held = cmd_valid_ && cmd_epoch_ == epoch && armed;
  deadline_ns_ = held ? std::max(deadline_ns, cmd_deadline_ns_) : deadline_ns;
  if (changed && have_cmd_plan_)
    for (int msg : cmd_plan_.event_msgs) refresh_live(msg);
}

void Endpoint::set_silent(const std::vector<int>& msgs) {
  std::lock_guard<std::mutex> lk(tx_mu_);
  silent_.assign(plan_.size(), false);
  for (int m : msgs) silent_.at(m) = true;
}

void Endpoint::push_event(Event e) {
  std::lock_guard<std::mutex> lk(ev_mu_);
  if (events_.size() < kMaxEvents) events_.push_back(std::move(e));
}

void Endpoint::push_event(int kind, int64_t mono_ns, std::string detail, uint64_t epoch) {
  Event e;
  e.kind = kind;
  e.mono_ns = mono_ns;
  e.detail = std::move(detail);
  e.epoch = epoch;
  push_event(std::move(e));
}

// tx_mu_ held
bool Endpoint::window_open(int64_t now_ns, std::string* why) {
  if (!armed_ || expired_epoch_ == epoch_) return false;
  if (now_ns >= deadline_ns_) {
    *why = "watchdog: no command for " +
           std::to_string((now_ns - deadline_ns_) / 1000) + " us past its deadline";
    return false;
  }
  for (auto& [msg, limit] : guard_) {
    int64_t last = rx_ns_[msg].load(std::memory_order_relaxed);
    if (last < 0 || now_ns - last > limit) {
      *why = "feedback lost: " + plan_[msg].name + " age " +
             (last < 0 ? std::string("never") : std::to_string((now_ns - last) / 1000) + " us") +
             " > " + std::to_string(limit / 1000) + " us";
      return false;
    }
  }
  return true;
}

// tx_mu_ held
bool Endpoint::live_at(int64_t now_ns) {
  bool was_armed = armed_ && expired_epoch_ != epoch_;
  std::string why;
  bool live = window_open(now_ns, &why);
  if (was_armed && !live) {  // the window shuts: latched until a new epoch
    expired_epoch_ = epoch_;
    ++expiries_;
    // the epoch: the owner may have armed again before it reads this
    push_event(Event::kExpired, now_ns, std::move(why), epoch_);
  }
  return live;
}

void Endpoint::wake_owner() {
  int (*fn)(void*);
  void* arg;
  {
    std::lock_guard<std::mutex> lk(rx_mu_);
    fn = trigger_fn_;
    arg = trigger_arg_;
  }
  if (fn) {
    fn(arg);
    ++triggers_;
  }
}

// tx_mu_ held
bool Endpoint::send_msg(int msg, int64_t now_ns) {
  const MessagePlan& m = plan_[msg];
  const Content& c = content_[msg];
  if (!c.have || !tr_) return false;
  bool live = live_at(now_ns);
  Frame f;
  f.id = m.id;
  f.flags = static_cast<uint8_t>((m.extended ? kExtended : 0) | (m.send_fd ? kFd : 0) |
                                 (m.send_fd && m.brs ? kBrs : 0));
  f.len = static_cast<uint8_t>(m.length);
  std::memcpy(f.data.data(), live ? c.live.data() : c.safe.data(), m.length);
  int counter = tx_counter_[msg];
  if (m.prot.counter >= 0) tx_counter_[msg] = (counter + 1) % m.prot.counter_modulo;
  seal(m, f.data.data(), counter);
  std::string err;
  f.wall_s = wall_s();
  f.mono_ns = now_ns;
  std::lock_guard<std::mutex> sk(send_mu_);
  if (!tr_->send(f, &err)) {
    ++stats_[msg].tx_errors;
    push_event(Event::kTxError, now_ns, m.name + ": " + err);
    return false;
  }
  ++stats_[msg].sent;
  if (live) ++stats_[msg].live_sent;
  if (log_) {
    f.flags |= kTx;
    log_->push(f);
  }
  return true;
}

int Endpoint::send_due(int64_t now_ns, const std::vector<int>& forced) {
  std::lock_guard<std::mutex> lk(tx_mu_);
  double now_s = now_ns * 1e-9;
  int n = 0;
  for (size_t k = 0; k < cyclic_.size(); ++k) {
    int msg = cyclic_[k];
    if (!content_[msg].have) continue;
    bool force = std::find(forced.begin(), forced.end(), msg) != forced.end();
    if (force) {
      sched_.event(static_cast<int>(k), now_s, true);
      n += send_msg(msg, now_ns);
    } else if (sched_.due(static_cast<int>(k), now_s)) {
      n += send_msg(msg, now_ns);
    }
  }
  return n;
}

int Endpoint::events(const std::vector<int>& msgs, int64_t now_ns) {
  std::lock_guard<std::mutex> lk(tx_mu_);
  double now_s = now_ns * 1e-9;
  int n = 0;
  for (int msg : msgs) {
    int k = sched_of_.at(msg);
    if (k < 0 || !content_[msg].have) continue;
    if (sched_.event(k, now_s, false)) n += send_msg(msg, now_ns);
  }
  return n;
}

int Endpoint::force(int msg, int64_t now_ns) {
  std::lock_guard<std::mutex> lk(tx_mu_);
  int k = sched_of_.at(msg);
  if (k < 0 || !content_[msg].have) return 0;
  sched_.event(k, now_ns * 1e-9, true);
  return send_msg(msg, now_ns);
}

bool Endpoint::send_raw(const Frame& f, std::string* err) {
  std::lock_guard<std::mutex> lk(send_mu_);
  if (!tr_) {
    *err = "no transport";
    return false;
  }
  Frame g = f;
  g.wall_s = wall_s();
  if (!tr_->send(g, err)) return false;
  if (log_) {
    g.flags |= kTx;
    log_->push(g);
  }
  return true;
}

void Endpoint::queue_frame(int msg, const std::vector<double>& values, int64_t due_ns,
                           int mode, bool wake) {
  const MessagePlan& m = plan_.at(msg);
  if (static_cast<int>(values.size()) != m.n_payload)
    throw std::invalid_argument("queue_frame " + m.name + ": " + std::to_string(m.n_payload) +
                                " payload values expected");
  Frame f;
  f.id = m.id;
  f.flags = static_cast<uint8_t>((m.extended ? kExtended : 0) | (m.send_fd ? kFd : 0) |
                                 (m.send_fd && m.brs ? kBrs : 0));
  f.len = static_cast<uint8_t>(m.length);
  {
    std::lock_guard<std::mutex> lk(tx_mu_);
    if ((mode & kFrozen) && has_last_sealed_[msg]) {
      f.data = last_sealed_[msg];  // same bytes: same counter, same checksum
    } else {
      stats_[msg].clamped += encode_values(m, values.data(), f.data.data(), nullptr);
      int counter = tx_counter_[msg];
      if (m.prot.counter >= 0) tx_counter_[msg] = (counter + 1) % m.prot.counter_modulo;
      seal(m, f.data.data(), counter);
      last_sealed_[msg] = f.data;
      has_last_sealed_[msg] = true;
    }
  }
  if (mode & kDrop) return;  // encoded (the counter advanced), never sent
  if (mode & kBadCrc) {
    int b = m.prot.checksum_byte >= 0 ? m.prot.checksum_byte : m.length - 1;
    f.data[b] ^= 0x5A;
  }
  {
    std::lock_guard<std::mutex> lk(q_mu_);
    queue_.push(Queued{due_ns, queue_seq_++, msg, f});
  }
  if (wake) wake_for(due_ns);
}

void Endpoint::wake_for(int64_t due_ns) {
  // the loop's thread sleeps until its announced deadline: wake it for an earlier frame
  if (thread_.joinable() && due_ns < wake_at_ns_.load() && tr_) tr_->wake();
}

int Endpoint::flush_queue(int64_t now_ns) {
  std::vector<Queued> due;
  {
    std::lock_guard<std::mutex> lk(q_mu_);
    while (!queue_.empty() && queue_.top().due_ns <= now_ns + 1) {
      due.push_back(queue_.top());
      queue_.pop();
    }
  }
  if (due.empty()) return 0;
  std::vector<bool> silent;
  {
    std::lock_guard<std::mutex> lk(tx_mu_);
    silent = silent_;
  }
  int n = 0;
  std::lock_guard<std::mutex> sk(send_mu_);
  for (Queued& q : due) {
    if (silent[q.msg]) continue;  // fell silent while the frame was in flight
    std::string err;
    q.frame.wall_s = wall_s();
    q.frame.mono_ns = now_ns;
    if (!tr_ || !tr_->send(q.frame, &err)) {
      ++stats_[q.msg].tx_errors;
      continue;
    }
    ++stats_[q.msg].sent;
    ++n;
    if (log_) {
      q.frame.flags |= kTx;
      log_->push(q.frame);
    }
  }
  return n;
}

double Endpoint::next_due_s() const {
  auto* self = const_cast<Endpoint*>(this);
  std::lock_guard<std::mutex> lk(self->tx_mu_);
  double best = std::numeric_limits<double>::quiet_NaN();
  for (int k = 0; k < sched_.size(); ++k) {
    if (!content_[cyclic_[k]].have) continue;
    double t = sched_.next_due_s(k);
    if (std::isnan(t)) return -std::numeric_limits<double>::infinity();  // never sent: now
    if (std::isnan(best) || t < best) best = t;
  }
  std::lock_guard<std::mutex> qk(self->q_mu_);
  if (!queue_.empty()) {
    double q = queue_.top().due_ns * 1e-9;
    if (std::isnan(best) || q < best) best = q;
  }
  return best;
}

// ---- receiving ----------------------------------------------------------------------------

int Endpoint::find(uint32_t id, bool ext) const {
  for (size_t i = 0; i < plan_.size(); ++i)
    if (plan_[i].id == id && plan_[i].extended == ext) return static_cast<int>(i);
  return -1;
}

void Endpoint::fill_snapshot(SetRecord* r) {
  size_t n = plan_.size();
  r->values = values_;
  r->rx_ns.resize(n);
  for (size_t i = 0; i < n; ++i) r->rx_ns[i] = rx_ns_[i].load(std::memory_order_relaxed);
  r->updates = updates_;
  r->counters = rx_counter_;
}

// rx_mu_ held
void Endpoint::emit_set(bool complete) {
  SetRecord r;
  r.seq = set_seq_++;
  r.complete = complete;
  r.seen_mask = seen_;
  r.mono_ns = last_mono_;
  r.wall_s = last_wall_;
  r.periods = ref_periods_;
  ref_periods_ = 1;
  fill_snapshot(&r);
  if (have_state_plan_ && states_on_.load()) {  // ROS direct: the set's /ieds/state
    int64_t host = last_mono_ + state_plan_.mono_to_wall_ns;
    r.stamp_ns = state_plan_.smooth ? smooth_stamp(host, r.periods) : host;
    std::vector<uint8_t> buf;
    if (!spare_states_.empty()) {
      buf = std::move(spare_states_.back());
      spare_states_.pop_back();
    }
    build_state(r.stamp_ns, &buf);
    pending_states_.push_back(std::move(buf));
  }
  std::fill(updates_.begin(), updates_.end(), 0);
  seen_ = 0;
  (complete ? sets_complete_ : sets_incomplete_)++;
  if (records_.size() >= kMaxRecords) {
    records_.pop_front();
    ++sets_dropped_;
  }
  records_.push_back(std::move(r));
  rx_cv_.notify_one();
}

void Endpoint::handle_one(Frame& f) {
  if (log_) log_->push(f);
  if (f.flags & kError) {
    ++error_frames_;
    Event e;
    e.kind = Event::kErrorFrame;
    e.mono_ns = f.mono_ns;
    e.frame = f;
    push_event(std::move(e));
    return;
  }
  int msg = find(f.id, f.flags & kExtended);
  std::lock_guard<std::mutex> lk(rx_mu_);
  auto queue_item = [&](int reject, int counter, int lost, const double* vals) {
    if (!queue_rx_ || rx_items_.size() >= kMaxRxItems) return;
    RxItem it;
    it.msg = msg;
    it.reject = reject;
    it.id = f.id;
    it.extended = f.flags & kExtended;
    it.counter = counter;
    it.lost = lost;
    it.mono_ns = f.mono_ns;
    it.wall_s = f.wall_s;
    if (vals) it.values.assign(vals, vals + plan_[msg].n_payload);
    rx_items_.push_back(std::move(it));
  };
  if (msg < 0) {
    ++unknown_frames_;
    queue_item(static_cast<int>(Reject::kUnknownId), 0, 0, nullptr);
    return;
  }
  if (ignore_foreign_ && !rx_[msg]) return;
  const MessagePlan& m = plan_[msg];
  double vals[kMaxData * 8];
  int counter = 0;
  Reject r = check_frame(m, f, vals, &counter);
  int lost = 0;
  if (r == Reject::kNone && m.prot.counter >= 0) {
    int last = rx_counter_[msg];
    if (last >= 0) {
      int mod = m.prot.counter_modulo;
      int delta = ((counter - last) % mod + mod) % mod;
      if (delta == 0)
        r = Reject::kRepeatedCounter;
      else if (delta > max_delta_)
        r = Reject::kStaleCounter;
      else
        lost = delta - 1;
    }
  }
  MsgStats& st = stats_[msg];
  if (r != Reject::kNone) {
    ++st.rejected[static_cast<int>(r)];
    queue_item(static_cast<int>(r), counter, 0, nullptr);
    return;
  }
  rx_counter_[msg] = m.prot.counter >= 0 ? counter : -1;
  ++st.accepted;
  st.lost += lost;
  if (!rx_[msg]) ++st.foreign;
  if (m.mux_selector < 0) {
    std::memcpy(values_.data() + offsets_[msg], vals, sizeof(double) * m.n_payload);
  } else {  // a multiplexed frame updates its page: the other pages keep their latest values
    int64_t sel = mux_selector_value(m, f.data.data());
    for (int k = 0; k < m.n_payload; ++k) {
      int64_t mv = m.signals[m.payload[k]].mux_value;
      if (mv < 0 || mv == sel) values_[offsets_[msg] + k] = vals[k];
    }
  }
  rx_ns_[msg].store(f.mono_ns, std::memory_order_relaxed);
  rx_wall_[msg] = f.wall_s;
  ++updates_[msg];
  if (have_state_plan_) update_angles(msg, f.mono_ns);
  if (wake_msg_[msg]) wake_now_ = true;
  queue_item(-1, counter, lost, vals);
  if (msg == set_ref_ && m.prot.counter >= 0) {
    if (ref_counter_ >= 0) {
      int mod = m.prot.counter_modulo;
      int d = ((counter - ref_counter_) % mod + mod) % mod;
      ref_periods_ = d ? d : mod;
    }
    ref_counter_ = counter;
  }
  int pos = set_pos_[msg];
  if (pos >= 0) {
    uint64_t bit = uint64_t{1} << pos;
    if (seen_ & bit) emit_set(false);  // a member came twice: the set lost a frame
    seen_ |= bit;
    last_mono_ = f.mono_ns;
    last_wall_ = f.wall_s;
    have_last_ = true;
    if (seen_ == (n_members_ >= 64 ? ~uint64_t{0} : ((uint64_t{1} << n_members_) - 1)))
      emit_set(true);
  }
}

void Endpoint::handle_rx(Frame* frames, int n) {
  uint64_t before = set_seq_;
  for (int i = 0; i < n; ++i) handle_one(frames[i]);
  bool wake;
  {
    std::lock_guard<std::mutex> lk(rx_mu_);
    wake = wake_now_ || (set_seq_ != before &&
                         (wake_every_ <= 1 || records_.size() >= static_cast<size_t>(wake_every_)));
    wake_now_ = false;
  }
  publish_pending();
  if (wake) wake_owner();
}

int Endpoint::poll(int64_t now_ns, int64_t timeout_ns) {
  if (!tr_) return 0;
  Frame buf[64];
  int total = 0;
  while (true) {
    std::string err;
    int n = tr_->recv(buf, 64, total ? 0 : timeout_ns, &err);
    if (n < 0) {
      ++loop_errors_;
      push_event(Event::kRxError, now_ns, err);
      return total;
    }
    if (n == 0) return total;
    if (now_ns >= 0)
      for (int i = 0; i < n; ++i) buf[i].mono_ns = now_ns;  // simulated clock (lockstep)
    handle_rx(buf, n);
    total += n;
  }
}

void Endpoint::loop(int64_t max_wait_ns) {
  Frame buf[64];
  while (!stop_.load()) {
    int64_t now = monotonic_ns();
    send_due(now);
    flush_queue(now);
    // the absolute deadline of this wait: the next cyclic or queued frame, or max_wait
    int64_t deadline = now + max_wait_ns;
    double next = next_due_s();
    if (!std::isnan(next))
      deadline = std::isinf(next) ? now : std::min(deadline, static_cast<int64_t>(next * 1e9));
    // announce it, then look again: a frame queued before the announcement is seen here, one
    // queued after it wakes the thread (queue_frame)
    wake_at_ns_.store(deadline);
    double again = next_due_s();
    if (!std::isnan(again) && (std::isinf(again) || static_cast<int64_t>(again * 1e9) < deadline))
      deadline = now;
    int64_t wait = std::max<int64_t>(0, deadline - monotonic_ns());
    ++loop_passes_;
    if (wait == 0) ++loop_zero_waits_;
    std::string err;
    int n = tr_->recv(buf, 64, wait, &err);
    wake_at_ns_.store(INT64_MIN);
    if (stop_.load()) break;
    if (n < 0) {
      ++loop_errors_;
      push_event(Event::kRxError, now, err);
      timespec ts{0, 10000000};
      nanosleep(&ts, nullptr);
      continue;
    }
    handle_rx(buf, n);
  }
}

void Endpoint::start(int rt_priority, int64_t max_wait_ns) {
  if (thread_.joinable() || !tr_) return;
  stop_.store(false);
  thread_ = std::thread([this, max_wait_ns] { loop(max_wait_ns); });
  rt_priority_ = 0;
  if (rt_priority > 0) {
    sched_param sp{};
    sp.sched_priority = rt_priority;
    if (pthread_setschedparam(thread_.native_handle(), SCHED_FIFO, &sp) == 0)
      rt_priority_ = rt_priority;
  }
  pthread_setname_np(thread_.native_handle(), "ieds-canio");
}

void Endpoint::stop() {
  if (!thread_.joinable()) return;
  stop_.store(true);
  if (tr_) tr_->wake();
  thread_.join();
  std::lock_guard<std::mutex> lk(rx_mu_);
  rx_cv_.notify_all();
}

bool Endpoint::wait_set(int64_t timeout_ns, SetRecord* out) {
  std::unique_lock<std::mutex> lk(rx_mu_);
  if (records_.empty() && timeout_ns != 0)
    rx_cv_.wait_for(lk, std::chrono::nanoseconds(std::max<int64_t>(timeout_ns, 0)),
                    [&] { return !records_.empty() || stop_.load(); });
  if (records_.empty()) return false;
  *out = std::move(records_.front());
  records_.pop_front();
  return true;
}

bool Endpoint::close_set() {
  {
    std::lock_guard<std::mutex> lk(rx_mu_);
    if (!seen_) return false;
    emit_set(false);
  }
  publish_pending();
  return true;
}

bool Endpoint::latest(SetRecord* out) {
  std::lock_guard<std::mutex> lk(rx_mu_);
  out->seq = set_seq_;
  out->complete = false;
  out->seen_mask = seen_;
  out->mono_ns = last_mono_;
  out->wall_s = last_wall_;
  out->periods = ref_periods_;
  fill_snapshot(out);
  return have_last_;
}

std::vector<RxItem> Endpoint::take_rx() {
  std::lock_guard<std::mutex> lk(rx_mu_);
  std::vector<RxItem> out;
  out.swap(rx_items_);
  return out;
}

std::vector<Event> Endpoint::take_events() {
  std::lock_guard<std::mutex> lk(ev_mu_);
  std::vector<Event> out;
  out.swap(events_);
  return out;
}

std::vector<MsgStats> Endpoint::msg_stats() {
  std::lock_guard<std::mutex> a(tx_mu_);
  std::lock_guard<std::mutex> c(send_mu_);
  std::lock_guard<std::mutex> b(rx_mu_);
  return stats_;
}

TxSchedule Endpoint::schedule_copy() {
  std::lock_guard<std::mutex> lk(tx_mu_);
  return sched_;
}

TransportStats Endpoint::transport_stats() {
  std::lock_guard<std::mutex> lk(send_mu_);
  return tr_ ? tr_->stats : TransportStats{};
}

}  // namespace canio
