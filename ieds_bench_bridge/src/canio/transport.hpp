// Buses the compiled path reaches without Python: SocketCAN (can0, vcan0), the project's
// ieds_local bus (Unix-domain sockets between processes, wire-compatible with
// ieds_bench_bridge/can/localbus.py) and an in-process loopback (the one-process emulated
// bench). Adapters only python-can reaches (PCAN, Kvaser, Vector, slcan...) keep the Python
// path.
#pragma once

#include <condition_variable>
#include <deque>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "canio.hpp"

namespace canio {

struct TransportStats {
  uint64_t tx_frames = 0;
  uint64_t tx_dropped = 0;   // a receiver's buffer was full (ieds_local) / ENOBUFS
  uint64_t tx_errors = 0;
  uint64_t rx_frames = 0;
  uint64_t rx_invalid = 0;
  uint64_t rx_fd_dropped = 0;
};

class Transport {
 public:
  virtual ~Transport() = default;
  // Send one frame; false with *err on a hard error (drops are counted, not errors).
  virtual bool send(const Frame& f, std::string* err) = 0;
  // Up to max frames, waiting at most timeout_ns (0: poll; <0: forever); -1 on error.
  virtual int recv(Frame* out, int max, int64_t timeout_ns, std::string* err) = 0;
  // Interrupt a recv in progress (stop).
  virtual void wake() = 0;
  virtual void close() = 0;
  virtual std::string describe() const = 0;
  virtual bool fd_capable() const = 0;
  TransportStats stats;
};

// ieds_local: one member of a channel (localbus.py's module docstring, Wire format).
std::unique_ptr<Transport> open_local(const std::string& channel, const std::string& directory,
                                      bool fd, int send_buffer_bytes);
// SocketCAN raw socket on an interface (CAN FD frames if fd); throws std::runtime_error.
std::unique_ptr<Transport> open_socketcan(const std::string& ifname, bool fd);

// In-process bus: every member receives the frames of the others.
class LoopbackHub : public std::enable_shared_from_this<LoopbackHub> {
 public:
  struct Member {
    std::mutex mu;
    std::condition_variable cv;
    std::deque<Frame> queue;
    bool woken = false;
    bool closed = false;
  };
  std::shared_ptr<Member> join();
  void leave(const std::shared_ptr<Member>& m);
  void broadcast(const Member* from, const Frame& f);

 private:
  std::mutex mu_;
  std::vector<std::shared_ptr<Member>> members_;
};
std::unique_ptr<Transport> open_loopback(const std::shared_ptr<LoopbackHub>& hub);

}  // namespace canio
