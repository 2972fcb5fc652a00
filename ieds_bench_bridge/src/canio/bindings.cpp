// Python bindings of the compiled CAN path: ieds_bench_bridge.can._canio. Every call that
// waits, sends or receives releases the GIL; the Python wrapper is ieds_bench_bridge/can/
// native.py (plan compilation from the DBC, typed API).
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <cstring>
#include <stdexcept>

#include "canio.hpp"
#include "endpoint.hpp"
#include "transport.hpp"

namespace py = pybind11;
using namespace canio;

namespace {

template <typename T>
T get(const py::dict& d, const char* key, T def) {
  return d.contains(key) ? d[key].cast<T>() : def;
}

std::vector<uint8_t> bytes_of(const py::dict& d, const char* key) {
  if (!d.contains(key) || d[key].is_none()) return {};
  std::string s = d[key].cast<py::bytes>();
  return {s.begin(), s.end()};
}

MessagePlan message_from(const py::dict& d) {
  MessagePlan m;
  m.name = d["name"].cast<std::string>();
  m.id = d["id"].cast<uint32_t>();
  m.extended = get<bool>(d, "extended", false);
  m.fd = get<bool>(d, "fd", false);
  m.send_fd = get<bool>(d, "send_fd", m.fd);
  m.brs = get<bool>(d, "brs", false);
  m.length = d["length"].cast<int>();
  if (m.length < 0 || m.length > kMaxData)
    throw std::invalid_argument("message " + m.name + ": length " + std::to_string(m.length));
  for (auto item : d["signals"].cast<py::list>()) {
    py::dict s = item.cast<py::dict>();
    SignalPlan p;
    p.name = s["name"].cast<std::string>();
    p.shift = s["shift"].cast<int>();
    p.length = s["length"].cast<int>();
    p.big_endian = get<bool>(s, "big_endian", false);
    p.is_signed = get<bool>(s, "signed", false);
    p.float_bits = get<int>(s, "float_bits", 0);
    p.scale = get<double>(s, "scale", 1.0);
    p.offset = get<double>(s, "offset", 0.0);
    p.raw_min = get<int64_t>(s, "raw_min", 0);
    p.raw_max = get<int64_t>(s, "raw_max", 0);
    p.check_range = get<bool>(s, "check_range", false);
    p.wraps = get<bool>(s, "wraps", false);
    p.minimum = get<double>(s, "minimum", p.raw_min * p.scale + p.offset);
    p.mux_value = get<int64_t>(s, "mux_value", -1);
    if (p.length < 1 || p.length > 64 || p.shift < 0 || p.shift + p.length > 8 * m.length)
      throw std::invalid_argument("signal " + m.name + "." + p.name + ": field outside the payload");
    m.signals.push_back(std::move(p));
  }
  m.mux_selector = get<int>(d, "mux_selector", -1);
  Protection& pr = m.prot;
  pr.counter = get<int>(d, "counter", -1);
  pr.counter_modulo = get<int>(d, "counter_modulo", 16);
  pr.checksum = get<int>(d, "checksum", -1);
  pr.checksum_byte = get<int>(d, "checksum_byte", -1);
  pr.algo = static_cast<Checksum>(get<int>(d, "algo", 0));
  pr.poly = get<uint8_t>(d, "poly", 0x1D);
  pr.init = get<uint8_t>(d, "init", 0xFF);
  pr.xorout = get<uint8_t>(d, "xorout", 0xFF);
  pr.prefix[0] = bytes_of(d, "prefix_even");
  pr.prefix[1] = d.contains("prefix_odd") ? bytes_of(d, "prefix_odd") : pr.prefix[0];
  int n = static_cast<int>(m.signals.size());
  if (pr.counter >= n || pr.checksum >= n || m.mux_selector >= n)
    throw std::invalid_argument("message " + m.name + ": protection signal index out of range");
  if (pr.checksum >= 0 && (pr.checksum_byte < 0 || pr.checksum_byte >= m.length))
    throw std::invalid_argument("message " + m.name + ": checksum byte out of range");
  if (pr.counter >= 0 && pr.counter_modulo < 2)
    throw std::invalid_argument("message " + m.name + ": counter modulo < 2");
  compile_message(m);
  return m;
}

std::vector<MessagePlan> plan_from(const py::list& msgs) {
  std::vector<MessagePlan> out;
  for (auto m : msgs) out.push_back(message_from(m.cast<py::dict>()));
  return out;
}

py::object record_to_py(const SetRecord& r) {
  py::dict d;
  d["seq"] = r.seq;
  d["complete"] = r.complete;
  d["seen_mask"] = r.seen_mask;
  d["mono_ns"] = r.mono_ns;
  d["wall_s"] = r.wall_s;
  d["periods"] = r.periods;
  d["stamp_ns"] = r.stamp_ns;
  d["values"] = py::array_t<double>(r.values.size(), r.values.data());
  d["rx_ns"] = py::array_t<int64_t>(r.rx_ns.size(), r.rx_ns.data());
  d["updates"] = py::array_t<uint32_t>(r.updates.size(), r.updates.data());
  d["counters"] = py::array_t<int>(r.counters.size(), r.counters.data());
  return d;
}

Source source_from(const py::handle& h) {
  auto t = h.cast<py::tuple>();
  Source s;
  s.kind = t[0].cast<int>();
  s.idx = t[1].cast<int>();
  s.factor = t.size() > 2 ? t[2].cast<double>() : 1.0;
  return s;
}

StatePlan state_plan_from(const py::dict& d, int n_values, int n_messages) {
  StatePlan p;
  p.tmpl = bytes_of(d, "template");
  p.stamp_offset = d["stamp_offset"].cast<int>();
  auto check = [&](const Source& s) {
    if (s.kind < kSrcNan || s.kind > kSrcScaled ||
        ((s.kind == kSrcValue || s.kind == kSrcScaled) && (s.idx < 0 || s.idx >= n_values)))
      throw std::invalid_argument("state plan: source (" + std::to_string(s.kind) + ", " +
                                  std::to_string(s.idx) + ") outside the values");
  };
  for (auto item : d["slots"].cast<py::list>()) {
    auto t = item.cast<py::tuple>();
    StateSlot s;
    s.offset = t[0].cast<int>();
    s.cond = t[1].cast<int>();
    s.cond_msg = t[2].cast<int>();
    s.cond_src = source_from(t[3]);
    s.a = source_from(t[4]);
    s.b = source_from(t[5]);
    if (s.cond == kCondRx && (s.cond_msg < 0 || s.cond_msg >= n_messages))
      throw std::invalid_argument("state plan: condition on message " +
                                  std::to_string(s.cond_msg) + " outside the plan");
    check(s.cond_src);
    check(s.a);
    check(s.b);
    p.slots.push_back(s);
  }
  for (auto item : d["angles"].cast<py::list>()) {
    auto t = item.cast<py::tuple>();
    p.angles.push_back(AngleSpec{t[0].cast<int>(), t[1].cast<int>(), t[2].cast<int>()});
  }
  for (const auto& s : p.slots) {
    for (const Source* x : {&s.cond_src, &s.a, &s.b})
      if (x->kind == kSrcAngle && (x->idx < 0 || x->idx >= static_cast<int>(p.angles.size())))
        throw std::invalid_argument("state plan: angle source outside the angles");
  }
  p.smooth = get<bool>(d, "smooth", true);
  p.period_ns = get<int64_t>(d, "period_ns", 1000000);
  p.alpha = get<double>(d, "alpha", 0.02);
  p.resync_ns = get<int64_t>(d, "resync_ns", 5000000);
  p.mono_to_wall_ns = get<int64_t>(d, "mono_to_wall_ns", 0);
  return p;
}

CommandPlan command_plan_from(const py::dict& d) {
  CommandPlan p;
  p.tmpl = bytes_of(d, "template");
  for (auto item : d["spans"].cast<py::list>()) {
    auto t = item.cast<py::tuple>();
    int a = t[0].cast<int>(), b = t[1].cast<int>();
    if (a < 0 || b < a || b > static_cast<int>(p.tmpl.size()))
      throw std::invalid_argument("command plan: span outside the message");
    p.spans.emplace_back(a, b);
  }
  p.stamp_offset = d["stamp_offset"].cast<int>();
  p.pos_offset = d["pos_offset"].cast<int>();
  p.n_pos = d["n_pos"].cast<int>();
  p.i_torque = d["i_torque"].cast<int>();
  auto h = d["i_harmonic"].cast<std::vector<int>>();
  if (h.size() != 4) throw std::invalid_argument("command plan: 4 harmonic voltages");
  for (int k = 0; k < 4; ++k) p.i_harmonic[k] = h[k];
  p.has_harmonic = d["has_harmonic"].cast<bool>();
  p.torque_limit = d["torque_limit"].cast<double>();
  p.harmonic_limit = d["harmonic_limit"].cast<double>();
  p.watchdog_ns = d["watchdog_ns"].cast<int64_t>();
  p.event_msgs = d["event_msgs"].cast<std::vector<int>>();
  for (auto item : d["signals"].cast<py::list>())
    p.signals.push_back(item.cast<std::vector<std::pair<int, int>>>());
  if (p.stamp_offset < 0 || p.stamp_offset + 8 > static_cast<int>(p.tmpl.size()))
    throw std::invalid_argument("command plan: stamp outside the message");
  return p;
}

py::bytes to_bytes(const std::vector<uint8_t>& v) {
  return py::bytes(reinterpret_cast<const char*>(v.data()), v.size());
}

Frame frame_from(uint32_t id, py::bytes data, int flags) {
  std::string s = data;
  if (s.size() > kMaxData) throw std::invalid_argument("frame of more than 64 bytes");
  Frame f;
  f.id = id;
  f.flags = static_cast<uint8_t>(flags);
  f.len = static_cast<uint8_t>(s.size());
  std::memcpy(f.data.data(), s.data(), s.size());
  return f;
}

// The codec alone (tests and tools): encode and check frames of a plan without a bus.
struct PyCodec {
  std::vector<MessagePlan> plan;
  explicit PyCodec(const py::list& msgs) : plan(plan_from(msgs)) {}
  const MessagePlan& at(int i) const {
    if (i < 0 || i >= static_cast<int>(plan.size())) throw std::out_of_range("message index");
    return plan[i];
  }
  py::tuple encode(int msg, const std::vector<double>& values, int counter) const {
    const MessagePlan& m = at(msg);
    if (static_cast<int>(values.size()) != m.n_payload)
      throw std::invalid_argument(m.name + ": " + std::to_string(m.n_payload) + " values expected");
    std::array<uint8_t, kMaxData> p{};
    std::string first;
    int clamps = encode_values(m, values.data(), p.data(), &first);
    seal(m, p.data(), counter);
    return py::make_tuple(py::bytes(reinterpret_cast<char*>(p.data()), m.length), clamps, first);
  }
  py::tuple check(int msg, py::bytes data, bool is_fd) const {
    const MessagePlan& m = at(msg);
    std::string s = data;
    Frame f;
    f.len = static_cast<uint8_t>(std::min<size_t>(s.size(), kMaxData));
    std::memcpy(f.data.data(), s.data(), f.len);
    if (s.size() > kMaxData) f.len = 0xFF;  // never a valid length
    f.flags = is_fd ? kFd : 0;
    std::vector<double> vals(m.n_payload);
    int counter = 0;
    Reject r = check_frame(m, f, vals.data(), &counter);
    return py::make_tuple(static_cast<int>(r), vals, counter);
  }
  int crc(int msg, py::bytes data, int counter) const {
    const MessagePlan& m = at(msg);
    std::string s = data;
    std::array<uint8_t, kMaxData> p{};
    std::memcpy(p.data(), s.data(), std::min<size_t>(s.size(), kMaxData));
    return checksum(m, p.data(), counter);
  }
};

}  // namespace

PYBIND11_MODULE(_canio, mod) {
  mod.doc() = "Compiled CAN path of the IEDS bench bridge (see ieds_bench_bridge.can.native)";
  mod.attr("REJECT_NAMES") = py::make_tuple(
      "unknown_id", "wrong_format", "wrong_length", "bad_crc", "reserved_bits", "undecodable",
      "out_of_range", "repeated_counter", "stale_counter");
  mod.attr("FLAG_EXTENDED") = static_cast<int>(kExtended);
  mod.attr("FLAG_REMOTE") = static_cast<int>(kRemote);
  mod.attr("FLAG_ERROR") = static_cast<int>(kError);
  mod.attr("FLAG_FD") = static_cast<int>(kFd);
  mod.attr("FLAG_BRS") = static_cast<int>(kBrs);
  mod.attr("FLAG_TX") = static_cast<int>(kTx);
  mod.def("monotonic_ns", &monotonic_ns);

  py::class_<PyCodec>(mod, "Codec")
      .def(py::init<const py::list&>())
      .def("encode", &PyCodec::encode, py::arg("msg"), py::arg("values"), py::arg("counter"))
      .def("check", &PyCodec::check, py::arg("msg"), py::arg("data"), py::arg("is_fd"))
      .def("checksum", &PyCodec::crc, py::arg("msg"), py::arg("data"), py::arg("counter"));

  py::class_<TxSchedule>(mod, "Schedule")
      .def(py::init([](const std::vector<double>& cycles) {
        TxSchedule s;
        for (double c : cycles) s.add(c);
        return s;
      }))
      .def("due", &TxSchedule::due)
      .def("event", &TxSchedule::event, py::arg("i"), py::arg("now_s"), py::arg("force") = false)
      .def("next_due_s", &TxSchedule::next_due_s)
      .def("event_sent", &TxSchedule::event_sent)
      .def("event_deferred", &TxSchedule::event_deferred)
      .def("cyclic_sent", &TxSchedule::cyclic_sent);

  py::class_<LoopbackHub, std::shared_ptr<LoopbackHub>>(mod, "LoopbackHub").def(py::init<>());

  using R = py::call_guard<py::gil_scoped_release>;
  py::class_<Endpoint>(mod, "Endpoint")
      .def(py::init([](const py::list& msgs, int max_counter_delta) {
             return std::make_unique<Endpoint>(plan_from(msgs), max_counter_delta);
           }),
           py::arg("messages"), py::arg("max_counter_delta"))
      .def("attach_local",
           [](Endpoint& e, const std::string& channel, const std::string& directory, bool fd,
              int sndbuf) { e.attach(open_local(channel, directory, fd, sndbuf)); },
           py::arg("channel"), py::arg("directory"), py::arg("fd"), py::arg("send_buffer_bytes"))
      .def("attach_socketcan",
           [](Endpoint& e, const std::string& ifname, bool fd) {
             e.attach(open_socketcan(ifname, fd));
           },
           py::arg("ifname"), py::arg("fd"))
      .def("attach_loopback",
           [](Endpoint& e, std::shared_ptr<LoopbackHub> hub) { e.attach(open_loopback(hub)); })
      .def("open_log", &Endpoint::open_log)
      .def("set_rx", &Endpoint::set_rx)
      .def("set_cyclic", &Endpoint::set_cyclic)
      .def("set_state_set", &Endpoint::set_state_set)
      .def("set_queue_rx", &Endpoint::set_queue_rx)
      .def("set_ignore_foreign", &Endpoint::set_ignore_foreign)
      .def("set_guard", &Endpoint::set_guard)
      .def("set_trigger", &Endpoint::set_trigger, py::arg("fn"), py::arg("arg"))
      .def("reset_rx", &Endpoint::reset_rx)
      .def("reset_tx", &Endpoint::reset_tx)
      .def("set_content",
           [](Endpoint& e, int msg, const std::vector<double>& live,
              const std::vector<double>& safe) {
             std::string first;
             int n = e.set_content(msg, live, safe, &first);
             return py::make_tuple(n, first);
           })
      .def("set_window", &Endpoint::set_window, R())
      .def("set_silent", &Endpoint::set_silent)
      .def("send_due", &Endpoint::send_due, py::arg("now_ns"),
           py::arg("forced") = std::vector<int>{}, R())
      .def("events", &Endpoint::events, R())
      .def("force", &Endpoint::force, R())
      .def("send_raw",
           [](Endpoint& e, uint32_t id, py::bytes data, int flags) {
             Frame f = frame_from(id, data, flags);
             std::string err;
             bool ok;
             {
               py::gil_scoped_release rel;
               ok = e.send_raw(f, &err);
             }
             if (!ok) throw std::runtime_error(err);
           })
      .def("queue_frame",
           [](Endpoint& e, int msg, py::array_t<double, py::array::c_style | py::array::forcecast>
                  values, int64_t due_ns, int mode) {
             auto r = values.unchecked<1>();
             std::vector<double> v(r.data(0), r.data(0) + r.shape(0));
             e.queue_frame(msg, v, due_ns, mode);
           })
      .def("queue_frames_flat",
           [](Endpoint& e, const std::vector<int>& msgs,
              py::array_t<double, py::array::c_style | py::array::forcecast> flat,
              const std::vector<int64_t>& due, const std::vector<int>& modes) {
             auto r = flat.unchecked<1>();
             const double* p = r.data(0);
             py::ssize_t left = r.shape(0);
             std::vector<std::vector<double>> values;
             for (size_t k = 0; k < msgs.size(); ++k) {
               int n = e.plan().at(msgs[k]).n_payload;
               if (left < n) throw std::invalid_argument("queue_frames_flat: too few values");
               values.emplace_back(p, p + n);
               p += n;
               left -= n;
             }
             if (due.size() < msgs.size() || modes.size() < msgs.size())
               throw std::invalid_argument("queue_frames_flat: one due time and mode per frame");
             py::gil_scoped_release rel;
             int64_t first = INT64_MAX;
             for (size_t k = 0; k < msgs.size(); ++k) {
               e.queue_frame(msgs[k], values[k], due[k], modes[k], false);
               first = std::min(first, due[k]);
             }
             e.wake_for(first);           // one wake-up for the whole tick
           })
      .def("queue_frames",
           [](Endpoint& e, const std::vector<int>& msgs,
              const std::vector<std::vector<double>>& values, const std::vector<int64_t>& due,
              const std::vector<int>& modes) {
             for (size_t k = 0; k < msgs.size(); ++k)
               e.queue_frame(msgs[k], values.at(k), due.at(k), modes.at(k));
           })
      .def("flush_queue", &Endpoint::flush_queue, R())
      .def("next_due_s", &Endpoint::next_due_s)
      .def("poll", &Endpoint::poll, py::arg("now_ns"), py::arg("timeout_ns"), R())
      .def("start", &Endpoint::start, py::arg("rt_priority"), py::arg("max_wait_ns"), R())
      .def("stop", &Endpoint::stop, R())
      .def_property_readonly("running", &Endpoint::running)
      .def_property_readonly("rt_priority", &Endpoint::rt_priority)
      .def_property_readonly("transport", &Endpoint::transport_name)
      .def_property_readonly("value_offsets", &Endpoint::value_offsets)
      .def("wait_set",
           [](Endpoint& e, double timeout_s) -> py::object {
             SetRecord r;
             bool got;
             {
               py::gil_scoped_release rel;
               got = e.wait_set(static_cast<int64_t>(timeout_s * 1e9), &r);
             }
             return got ? record_to_py(r) : py::none();
           })
      .def("latest",
           [](Endpoint& e) {
             SetRecord r;
             bool got = e.latest(&r);
             py::object d = record_to_py(r);
             d["received"] = got;
             return d;
           })
      .def("ros_set_api", &Endpoint::ros_set_api, py::arg("take"), py::arg("publish"),
           py::arg("set_callback"))
      .def("ros_set_state",
           [](Endpoint& e, const py::dict& plan, uintptr_t publisher) {
             int n = 0;
             for (const auto& m : e.plan()) n += m.n_payload;
             e.ros_set_state(state_plan_from(plan, n, static_cast<int>(e.plan().size())),
                             publisher);
           },
           py::arg("plan"), py::arg("publisher"))
      .def("ros_set_command",
           [](Endpoint& e, const py::dict& plan, uintptr_t subscription) {
             CommandPlan p = command_plan_from(plan);
             py::gil_scoped_release rel;  // the callback may run at once (messages waiting)
             e.ros_set_command(std::move(p), subscription);
           },
           py::arg("plan"), py::arg("subscription"))
      .def("ros_enable", &Endpoint::ros_enable, py::arg("states"), py::arg("commands"))
      .def("ros_detach", &Endpoint::ros_detach, R())
      .def("set_wake", &Endpoint::set_wake, py::arg("msgs"), py::arg("every_sets"))
      .def("set_record_stamps", &Endpoint::set_record_stamps)
      .def("apply_command",
           [](Endpoint& e, const std::vector<double>& v, int64_t rx_ns, int64_t stamp_ns,
              bool owner, int64_t send_ns) {
             if (v.size() != 5)
               throw std::invalid_argument("apply_command: torque and 4 harmonic voltages");
             std::array<double, 5> a{{v[0], v[1], v[2], v[3], v[4]}};
             py::gil_scoped_release rel;
             return e.apply_command(a, rx_ns, stamp_ns, owner, send_ns);
           },
           py::arg("values"), py::arg("rx_ns"), py::arg("stamp_ns"), py::arg("owner"),
           py::arg("send_ns") = -1)
      .def("take_commands",
           [](Endpoint& e) {
             CommandReport r = e.take_commands();
             py::dict d;
             d["taken"] = r.taken;
             d["disarmed"] = r.disarmed;
             d["forwarded"] = r.forwarded;
             d["last"] = r.have_last ? py::object(py::make_tuple(
                                           std::vector<double>(r.last.begin(), r.last.end()),
                                           r.last_rx_ns, r.last_stamp_ns, r.last_epoch,
                                           r.last_armed))
                                     : py::object(py::none());
             d["gaps_ns"] = r.gaps_ns;
             d["latency_ns"] = r.latency_ns;
             d["stamps"] = r.stamps;
             return d;
           })
      .def("take_forwarded",
           [](Endpoint& e) {
             py::list out;
             for (auto& [t, s] : e.take_forwarded()) out.append(py::make_tuple(t, py::bytes(s)));
             return out;
           })
      .def("rx_times", &Endpoint::rx_times)
      .def("take_sets_compact",
           [](Endpoint& e, const std::vector<int>& pick, const std::vector<int>& watch) {
             std::vector<SetRecord> briefs, watched;
             std::vector<double> picked;
             SetRecord merged;
             size_t n = e.take_sets_compact(pick, watch, &briefs, &picked, &merged, &watched);
             py::list sets;
             for (const auto& b : briefs)
               sets.append(py::make_tuple(b.complete, b.mono_ns, b.wall_s, b.periods,
                                          b.seen_mask, b.stamp_ns));
             py::array_t<double> arr({static_cast<py::ssize_t>(n),
                                      static_cast<py::ssize_t>(pick.size())});
             if (!picked.empty())
               std::memcpy(arr.mutable_data(), picked.data(), picked.size() * sizeof(double));
             py::list w;
             for (const auto& r : watched) w.append(record_to_py(r));
             return py::make_tuple(sets, arr, n ? record_to_py(merged) : py::object(py::none()),
                                   w);
           },
           py::arg("pick"), py::arg("watch"))
      .def("state_bytes", [](Endpoint& e, int64_t stamp) { return to_bytes(e.state_bytes(stamp)); })
      .def("take_built_states",
           [](Endpoint& e) {
             py::list out;
             for (auto& b : e.take_built_states()) out.append(to_bytes(b));
             return out;
           })
      .def("close_set", &Endpoint::close_set, R())
      .def("take_rx",
           [](Endpoint& e) {
             py::list out;
             for (auto& it : e.take_rx())
               out.append(py::make_tuple(it.msg, it.reject, it.id, it.extended, it.counter,
                                         it.lost, it.mono_ns, it.wall_s, it.values));
             return out;
           })
      .def("take_events",
           [](Endpoint& e) {
             py::list out;
             for (auto& ev : e.take_events())
               out.append(py::make_tuple(
                   ev.kind, ev.mono_ns, ev.detail, ev.frame.id,
                   py::bytes(reinterpret_cast<const char*>(ev.frame.data.data()), ev.frame.len),
                   ev.frame.flags, ev.epoch));
             return out;
           })
      .def("stats", [](Endpoint& e) {
        py::dict d;
        py::list msgs;
        auto st = e.msg_stats();
        TxSchedule sch = e.schedule_copy();
        for (size_t i = 0; i < st.size(); ++i) {
          py::dict m;
          m["accepted"] = st[i].accepted;
          m["lost"] = st[i].lost;
          m["foreign"] = st[i].foreign;
          py::dict rej;
          for (int r = 0; r < static_cast<int>(Reject::kCount); ++r)
            if (st[i].rejected[r]) rej[reject_name(static_cast<Reject>(r))] = st[i].rejected[r];
          m["rejected"] = rej;
          m["sent"] = st[i].sent;
          m["live_sent"] = st[i].live_sent;
          m["tx_errors"] = st[i].tx_errors;
          m["clamped"] = st[i].clamped;
          msgs.append(m);
        }
        py::list sched;
        for (int k = 0; k < sch.size(); ++k)
          sched.append(py::make_tuple(sch.event_sent(k), sch.event_deferred(k),
                                      sch.cyclic_sent(k)));
        TransportStats t = e.transport_stats();
        d["messages"] = msgs;
        d["schedule"] = sched;
        d["sets_complete"] = e.sets_complete();
        d["sets_incomplete"] = e.sets_incomplete();
        d["sets_dropped"] = e.sets_dropped();
        d["unknown_frames"] = e.unknown_frames();
        d["error_frames"] = e.error_frames();
        d["expiries"] = e.expiries();
        d["loop_errors"] = e.loop_errors();
        d["triggers"] = e.triggers();
        d["states_published"] = e.states_published();
        d["publish_errors"] = e.publish_errors();
        d["take_errors"] = e.take_errors();
        d["loop_passes"] = e.loop_passes();
        d["loop_zero_waits"] = e.loop_zero_waits();
        d["log_frames"] = e.log_frames();
        d["log_errors"] = e.log_errors();
        d["tx_frames"] = t.tx_frames;
        d["tx_dropped"] = t.tx_dropped;
        d["tx_transport_errors"] = t.tx_errors;
        d["rx_frames"] = t.rx_frames;
        d["rx_invalid"] = t.rx_invalid;
        d["rx_fd_dropped"] = t.rx_fd_dropped;
        return d;
      });
}
