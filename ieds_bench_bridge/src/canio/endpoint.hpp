// One node on the bus, executing a compiled plan without the Python interpreter: receive,
// E2E check (alive counter, checksum), decode into the latest values and the period's state
// set; the host's send schedule (cyclic and on event), encode, counter, checksum, send; a
// queue of frames to send at given times (the emulated ECUs, with their latency); the CAN log.
//
// Safety: the content of every message this endpoint sends is a pair (live, safe) pushed by
// the owner (the Python safety core). Live content goes out only while the owner's window is
// open: armed, before the command deadline (the watchdog: last command + watchdog age), and
// while every guarded received message is fresh (its staleness limit). Otherwise the safe
// content (zero torque, disabled) goes out and the window stays shut until the owner opens a
// new one (a new arming): an interpreter that stalls past its watchdog cannot leave torque on
// the bus. The owner hears of it (event kExpired) and disarms.
#pragma once

#include <atomic>
#include <condition_variable>
#include <deque>
#include <memory>
#include <mutex>
#include <queue>
#include <string>
#include <thread>
#include <vector>

#include "canio.hpp"
#include "canlog.hpp"
#include "rosdirect.hpp"
#include "transport.hpp"

namespace canio {

struct SetRecord {
  uint64_t seq = 0;
  bool complete = true;
  uint64_t seen_mask = 0;   // bit k: set member k arrived
  int64_t mono_ns = 0;      // host receive time of the set's last frame (steady clock)
  double wall_s = 0.0;      // its interface stamp
  int periods = 1;          // periods since the previous set (reference member's counter)
  int64_t stamp_ns = 0;     // ROS direct: the stamp /ieds/state went out with (0: not sent)
  std::vector<double> values;     // every received message's latest payload values
  std::vector<int64_t> rx_ns;     // per message: last accepted frame (-1: never)
  std::vector<uint32_t> updates;  // per message: frames accepted since the previous record
  std::vector<int> counters;      // per message: last accepted counter (-1: none)
};

struct RxItem {  // one received frame for the owner (take_rx)
  int msg = -1;             // -1: id not in the plan
  int reject = -1;          // Reject, or -1 when accepted
  uint32_t id = 0;
  bool extended = false;
  int counter = 0;
  int lost = 0;
  int64_t mono_ns = 0;
  double wall_s = 0.0;
  std::vector<double> values;
};

struct Event {
  enum Kind : int { kErrorFrame = 0, kTxError = 1, kRxError = 2, kExpired = 3 };
  int kind = 0;
  int64_t mono_ns = 0;
  std::string detail;
  Frame frame;
  uint64_t epoch = 0;  // kExpired: the arming (window epoch) whose window shut
};

// Flags of queue_frame (the emulated ECUs' feedback faults; they combine).
enum QueueMode : int { kNormal = 0, kFrozen = 1, kBadCrc = 2, kDrop = 4 };

struct MsgStats {
  uint64_t accepted = 0, lost = 0, foreign = 0;
  uint64_t rejected[static_cast<int>(Reject::kCount)] = {};
  uint64_t sent = 0, live_sent = 0, tx_errors = 0, clamped = 0;
};

class Endpoint {
 public:
  Endpoint(std::vector<MessagePlan> plan, int max_counter_delta);
  ~Endpoint();

  // ---- set-up (before start) ----
  void attach(std::unique_ptr<Transport> t);
  void open_log(const std::string& path);
  void set_rx(const std::vector<int>& msgs);
  void set_cyclic(const std::vector<int>& msgs, const std::vector<double>& cycles_s);
  void set_state_set(const std::vector<int>& members, int reference);
  void set_queue_rx(bool on) { queue_rx_ = on; }
  // frames of plan messages this endpoint does not receive are ignored (not decoded, not
  // counted): an emulated ECU does not listen to the other ECUs' feedback
  void set_ignore_foreign(bool on) { ignore_foreign_ = on; }
  void set_guard(const std::vector<int>& msgs, const std::vector<int64_t>& limits_ns);
  // Called (with arg) after every received burst that completed a state set: the owner's
  // wake-up, e.g. rcl_trigger_guard_condition on the guard condition its wait set waits on.
  void set_trigger(uintptr_t fn, uintptr_t arg);
  // Forget the last accepted alive counters (the bus recovered: the nodes restart theirs).
  void reset_rx();
  // Restart every alive counter this endpoint sends at 0 (an ECU restart).
  void reset_tx();

  // ---- content and the live window ----
  int set_content(int msg, const std::vector<double>& live, const std::vector<double>& safe,
                  std::string* clamped);
  void set_window(uint64_t epoch, bool armed, int64_t deadline_ns);
  void set_silent(const std::vector<int>& msgs);

  // ---- sending (any thread) ----
  // The cyclic frames due at now_ns, in the schedule's order; `forced` go out whatever the
  // schedule says (changed content: their cycle restarts), in the same pass.
  int send_due(int64_t now_ns, const std::vector<int>& forced = {});
  int events(const std::vector<int>& msgs, int64_t now_ns);
  int force(int msg, int64_t now_ns);
  bool send_raw(const Frame& f, std::string* err);
  // Encode now, send at due_ns (the loop's thread, or flush_queue); wake: wake the loop's
  // thread if it sleeps past due_ns (a batch wakes it once, with wake_for)
  void queue_frame(int msg, const std::vector<double>& values, int64_t due_ns, int mode,
                   bool wake = true);
  void wake_for(int64_t due_ns);
  int flush_queue(int64_t now_ns);
  double next_due_s() const;  // earliest cyclic backstop (NaN: none)

  // ---- receiving ----
  int poll(int64_t now_ns, int64_t timeout_ns);  // driven: take and process what waits
  void start(int rt_priority, int64_t max_wait_ns);
  void stop();
  bool running() const { return thread_.joinable(); }
  int rt_priority() const { return rt_priority_; }

  // ---- owner side ----
  bool wait_set(int64_t timeout_ns, SetRecord* out);
  // ROS direct: every queued set at once, compact -- per set its facts (`briefs`) and the
  // values at `pick` (NaN for -1), row after row; the newest record with the updates of all
  // (`merged`), and in full every earlier one that updated a message of `watch` (its
  // status frames). Returns the number of sets.
  size_t take_sets_compact(const std::vector<int>& pick, const std::vector<int>& watch,
                           std::vector<SetRecord>* briefs, std::vector<double>* picked,
                           SetRecord* merged, std::vector<SetRecord>* watched);
  bool latest(SetRecord* out);  // a snapshot now (no set)
  bool close_set();             // queue the set in progress as incomplete (false: none)
  std::vector<RxItem> take_rx();
  std::vector<Event> take_events();

  // ---- ROS direct (rosdirect.hpp, endpoint_ros.cpp) ----
  void ros_set_api(uintptr_t take, uintptr_t publish, uintptr_t set_callback);
  void ros_set_state(StatePlan plan, uintptr_t publisher);  // publisher 0: build, do not send
  void ros_set_command(CommandPlan plan, uintptr_t subscription);  // 0: none
  void ros_enable(bool states, bool commands);  // commands off: every command forwarded
  void ros_detach();  // no more callbacks into the engine (before the subscription goes)
  // Wake the owner (trigger) only: every `every_sets` sets, at once after a frame of `msgs`,
  // or when a command was forwarded (default: every set).
  void set_wake(const std::vector<int>& msgs, int every_sets);
  // A command into the frames (v: torque, d5, q5, d7, q7): while the window is open the
  // command's messages get it, the deadline moves to rx_ns + watchdog and they go out now (the
  // schedule's rate limit applies). owner: pushed back by the owner after its decision (not
  // counted as taken). Older than the newest applied: ignored. Returns the frames sent.
  // send_ns: the sending time (-1: now; a driven endpoint's simulated time)
  int apply_command(const std::array<double, 5>& v, int64_t rx_ns, int64_t stamp_ns, bool owner,
                    int64_t send_ns = -1);
  CommandReport take_commands();
  std::vector<std::pair<int64_t, std::string>> take_forwarded();  // (receipt, message)
  std::vector<int64_t> rx_times();  // per message: last accepted frame (-1: never)
  std::vector<uint8_t> state_bytes(int64_t stamp_ns);  // the state as it would go out
  // without a publisher: the states built per set (tests), else empty
  std::vector<std::vector<uint8_t>> take_built_states();
  void set_record_stamps(bool on);
  uint64_t states_published() const { return states_published_; }
  uint64_t publish_errors() const { return publish_errors_; }
  uint64_t take_errors() const { return take_errors_; }

  // ---- statistics ----
  const std::vector<MessagePlan>& plan() const { return plan_; }
  std::vector<MsgStats> msg_stats();
  TxSchedule schedule_copy();
  uint64_t sets_complete() const { return sets_complete_; }
  uint64_t sets_incomplete() const { return sets_incomplete_; }
  uint64_t sets_dropped() const { return sets_dropped_; }
  uint64_t unknown_frames() const { return unknown_frames_; }
  uint64_t error_frames() const { return error_frames_; }
  uint64_t expiries() const { return expiries_; }
  uint64_t loop_errors() const { return loop_errors_; }
  uint64_t triggers() const { return triggers_; }
  uint64_t loop_passes() const { return loop_passes_; }
  uint64_t loop_zero_waits() const { return loop_zero_waits_; }
  TransportStats transport_stats();
  uint64_t log_frames() const { return log_ ? log_->frames() : 0; }
  uint64_t log_errors() const { return log_ ? log_->errors() : 0; }
  std::string transport_name() const { return tr_ ? tr_->describe() : "none"; }
  std::vector<int> value_offsets() const { return offsets_; }

 private:
  int find(uint32_t id, bool ext) const;
  void handle_rx(Frame* frames, int n);
  void handle_one(Frame& f);
  void emit_set(bool complete);
  void fill_snapshot(SetRecord* out);
  bool window_open(int64_t now_ns, std::string* why);
  // window_open at now_ns, and the expiry it may be (latched, kExpired): tx_mu_ held
  bool live_at(int64_t now_ns);
  void wake_owner();  // the owner's trigger, if any
  bool send_msg(int msg, int64_t now_ns);  // tx_mu_ held
  void push_event(Event e);
  // An event without a frame (a tx/rx error, the window's expiry): kind, when, why, and for
  // an expiry the arming (window epoch) whose window shut.
  void push_event(int kind, int64_t mono_ns, std::string detail, uint64_t epoch = 0);
  void loop(int64_t max_wait_ns);
  // ROS direct (endpoint_ros.cpp)
  static void on_new_command(const void* user, size_t n);
  void take_dds_commands();
  void refresh_live(int msg);                           // tx_mu_ held
  void update_angles(int msg, int64_t mono_ns);         // rx_mu_ held
  double source_value(const Source& s) const;           // rx_mu_ held
  void build_state(int64_t stamp_ns, std::vector<uint8_t>* out) const;  // rx_mu_ held
  int64_t smooth_stamp(int64_t host_ns, int periods);   // rx_mu_ held
  void publish_pending();

  std::vector<MessagePlan> plan_;
  int max_delta_;
  std::unique_ptr<Transport> tr_;
  std::unique_ptr<CanLog> log_;
  std::vector<int> offsets_;  // value offset of each message in the snapshot
  int n_values_ = 0;

  // tx (tx_mu_)
  std::mutex tx_mu_;
  TxSchedule sched_;
  std::vector<int> cyclic_;        // schedule index -> message
  std::vector<int> sched_of_;      // message -> schedule index (-1)
  struct Content {
    bool have = false;
    std::array<uint8_t, kMaxData> live{}, safe{};
    std::vector<double> live_vals;  // the owner's live values (a command is laid over them)
  };
  std::vector<Content> content_;
  std::vector<int> tx_counter_;
  std::vector<std::array<uint8_t, kMaxData>> last_sealed_;
  std::vector<bool> has_last_sealed_;
  std::vector<bool> silent_;
  uint64_t epoch_ = 0, expired_epoch_ = ~uint64_t{0};
  bool armed_ = false;
  int64_t deadline_ns_ = INT64_MAX;
  std::vector<std::pair<int, int64_t>> guard_;
  struct Queued {
    int64_t due_ns;
    uint64_t seq;
    int msg;
    Frame frame;
    bool operator>(const Queued& o) const {
      return due_ns != o.due_ns ? due_ns > o.due_ns : seq > o.seq;
    }
  };
  std::mutex q_mu_;      // the send queue (the emulated ECUs' frames)
  std::mutex send_mu_;   // the transport's send side, the log, the send counters
  std::priority_queue<Queued, std::vector<Queued>, std::greater<Queued>> queue_;
  uint64_t queue_seq_ = 0;
  std::vector<MsgStats> stats_;    // tx fields under tx_mu_, rx fields under rx_mu_

  // rx (rx_mu_)
  std::mutex rx_mu_;
  std::condition_variable rx_cv_;
  std::vector<bool> rx_;
  std::vector<int> rx_counter_;
  std::vector<double> values_;
  std::vector<std::atomic<int64_t>> rx_ns_;
  std::vector<double> rx_wall_;
  std::vector<uint32_t> updates_;
  std::vector<int> set_pos_;       // message -> set member index (-1)
  int n_members_ = 0, set_ref_ = -1, ref_counter_ = -1, ref_periods_ = 1;
  uint64_t seen_ = 0;
  int64_t last_mono_ = 0;
  double last_wall_ = 0.0;
  bool have_last_ = false;
  std::deque<SetRecord> records_;
  uint64_t set_seq_ = 0;
  std::atomic<uint64_t> sets_complete_{0}, sets_incomplete_{0}, sets_dropped_{0};
  bool queue_rx_ = false;
  bool ignore_foreign_ = false;
  std::vector<RxItem> rx_items_;
  int (*trigger_fn_)(void*) = nullptr;
  void* trigger_arg_ = nullptr;
  std::atomic<uint64_t> triggers_{0};
  std::atomic<uint64_t> loop_passes_{0}, loop_zero_waits_{0};
  std::atomic<uint64_t> unknown_frames_{0}, error_frames_{0}, expiries_{0}, loop_errors_{0};

  std::mutex ev_mu_;
  std::vector<Event> events_;

  // ROS direct
  RclTakeSerialized rcl_take_ = nullptr;
  RclPublishSerialized rcl_publish_ = nullptr;
  RclSetOnNewMessage rcl_set_cb_ = nullptr;
  bool have_state_plan_ = false;
  StatePlan state_plan_;                    // rx_mu_
  std::vector<Unwrapped> unwrapped_;        // rx_mu_
  const void* state_pub_ = nullptr;
  std::atomic<bool> states_on_{false}, commands_on_{false};
  int64_t smooth_last_ = INT64_MIN;         // rx_mu_
  std::vector<std::vector<uint8_t>> pending_states_;  // rx_mu_: built, to publish
  std::vector<std::vector<uint8_t>> spare_states_;    // rx_mu_: buffers to reuse
  std::vector<std::vector<uint8_t>> built_states_;    // rx_mu_: no publisher (tests)
  std::vector<bool> wake_msg_;              // rx_mu_
  int wake_every_ = 1;
  bool wake_now_ = false;                   // rx_mu_
  std::atomic<uint64_t> states_published_{0}, publish_errors_{0}, take_errors_{0};
  // commands (cmd_mu_, taken before tx_mu_)
  std::mutex cmd_mu_;
  const void* cmd_sub_ = nullptr;
  bool have_cmd_plan_ = false;
  CommandPlan cmd_plan_;
  std::vector<int> cmd_slot_;               // message -> index into cmd_plan_.event_msgs (-1)
  CommandReport report_;
  std::vector<std::pair<int64_t, std::string>> forwarded_;
  std::atomic<int> in_callback_{0};
  int64_t last_taken_rx_ns_ = -1;
  bool record_stamps_ = false;
  std::vector<uint8_t> take_buf_;
  // the command laid over the live content (tx_mu_): valid in arming cmd_epoch_ only
  bool cmd_valid_ = false;
  uint64_t cmd_epoch_ = 0;
  std::array<double, 5> cmd_vals_{};
  int64_t cmd_rx_ns_ = INT64_MIN;
  int64_t cmd_deadline_ns_ = INT64_MIN;

  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::atomic<int64_t> wake_at_ns_{INT64_MIN};  // the loop thread's next wake-up (MIN: awake)
  int rt_priority_ = 0;
};

}  // namespace canio
