// SocketCAN, ieds_local and loopback transports (transport.hpp).
#include "transport.hpp"

#include <dirent.h>
#include <fcntl.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/epoll.h>
#include <sys/eventfd.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <map>
#include <random>
#include <set>
#include <stdexcept>

namespace canio {

namespace {

std::string errstr(const std::string& what) { return what + ": " + std::strerror(errno); }

// epoll_wait with a nanosecond timeout (epoll_pwait2, Linux >= 5.11; else whole
// milliseconds, rounded up: never early). timeout_ns < 0: forever.
int epoll_wait_ns(int ep, epoll_event* ev, int n, int64_t timeout_ns) {
  static bool have_pwait2 = true;
  if (have_pwait2) {
    timespec ts{static_cast<time_t>(timeout_ns / 1000000000), static_cast<long>(timeout_ns % 1000000000)};
    int k = epoll_pwait2(ep, ev, n, timeout_ns < 0 ? nullptr : &ts, nullptr);
    if (k >= 0 || errno != ENOSYS) return k;
    have_pwait2 = false;
  }
  int ms = timeout_ns < 0 ? -1 : timeout_ns == 0 ? 0 : static_cast<int>((timeout_ns + 999999) / 1000000);
  return epoll_wait(ep, ev, n, ms);
}

// ---- ieds_local ---------------------------------------------------------------------------
// Wire format of one datagram (little endian): version u8 (1), flags u8, dlc u8, reserved u8,
// arbitration id u32, sender id u32, sender timestamp f64 [s], then the data bytes.
constexpr int kHeader = 20;
constexpr uint8_t kWireVersion = 1;
constexpr int64_t kRecentChangeNs = 100000000;
std::atomic<int> g_local_counter{0};

bool valid_fd_length(int n) {
  return n <= 8 || n == 12 || n == 16 || n == 20 || n == 24 || n == 32 || n == 48 || n == 64;
}

bool mkdirs(const std::string& path) {
  std::string cur;
  size_t pos = 0;
  while (pos != std::string::npos) {
    pos = path.find('/', pos + 1);
    cur = path.substr(0, pos);
    if (cur.empty()) continue;
    if (mkdir(cur.c_str(), 0777) != 0 && errno != EEXIST) return false;
  }
  return true;
}

class LocalTransport : public Transport {
 public:
  LocalTransport(const std::string& channel, const std::string& directory, bool fd,
                 int send_buffer_bytes)
      : channel_(channel), dir_(directory + "/" + channel), fd_(fd), sndbuf_(send_buffer_bytes) {
    std::random_device rd;
    sender_id_ = (static_cast<uint32_t>(rd()) << 1) ^ static_cast<uint32_t>(rd());
    name_ = std::to_string(getpid()) + "-n" + std::to_string(g_local_counter++) + ".sock";
    listener_ = socket(AF_UNIX, SOCK_SEQPACKET | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    if (listener_ < 0) throw std::runtime_error(errstr("ieds_local: socket"));
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::string path = dir_ + "/" + name_;
    if (path.size() >= sizeof(addr.sun_path)) {
      ::close(listener_);
      throw std::runtime_error("ieds_local: socket path too long: " + path);
    }
    std::strncpy(addr.sun_path, path.c_str(), sizeof(addr.sun_path) - 1);
    bool bound = false;
    for (int attempt = 0; attempt < 5 && !bound; ++attempt) {
      if (!mkdirs(dir_)) break;
      if (bind(listener_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0) {
        bound = true;
      } else if (errno == EADDRINUSE) {
        unlink(path.c_str());
      } else if (errno != ENOENT) {
        break;
      }
    }
    if (!bound || listen(listener_, 128) != 0) {
      std::string e = errstr("ieds_local channel " + channel + ": cannot listen in " + dir_);
      ::close(listener_);
      throw std::runtime_error(e);
    }
    path_ = path;
    ep_ = epoll_create1(EPOLL_CLOEXEC);
    wake_ = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    add_epoll(listener_);
    add_epoll(wake_);
  }
  ~LocalTransport() override { close(); }

  bool fd_capable() const override { return fd_; }
  std::string describe() const override { return "ieds_local:" + channel_; }

  bool send(const Frame& f, std::string* err) override {
    if (closed_) {
      *err = "ieds_local channel " + channel_ + ": bus is shut down";
      return false;
    }
    bool is_fd = f.flags & kFd;
    if (is_fd && !fd_) {
      *err = "ieds_local channel " + channel_ + ": CAN FD frame on a bus opened with fd=False";
      return false;
    }
    if (is_fd ? !valid_fd_length(f.len) : f.len > 8) {
      *err = "ieds_local channel " + channel_ + ": " + std::to_string(f.len) +
             " data bytes is not a valid " + (is_fd ? "FD" : "classic") + " length";
      return false;
    }
    uint8_t buf[kHeader + kMaxData];
    buf[0] = kWireVersion;
    buf[1] = f.flags & 0x3F;
    buf[2] = f.len;
    buf[3] = 0;
    std::memcpy(buf + 4, &f.id, 4);
    std::memcpy(buf + 8, &sender_id_, 4);
    double stamp = wall_s();
    std::memcpy(buf + 12, &stamp, 8);
    std::memcpy(buf + kHeader, f.data.data(), f.len);
    refresh_peers();
    std::vector<std::string> dead;
    for (auto& [name, sock] : peers_) {
      ssize_t n = ::send(sock, buf, kHeader + f.len, MSG_DONTWAIT | MSG_NOSIGNAL);
      if (n < 0) {
        if (errno == EAGAIN || errno == EWOULDBLOCK) {
          ++stats.tx_dropped;
        } else if (errno == ECONNREFUSED || errno == ENOENT || errno == EPIPE ||
                   errno == ECONNRESET || errno == ENOTCONN) {
          dead.push_back(name);
        } else {
          *err = errstr("ieds_local channel " + channel_ + ": send to member " + name);
          ++stats.tx_errors;
          return false;
        }
      }
    }
    for (auto& name : dead) {
      ::close(peers_[name]);
      peers_.erase(name);
    }
    ++stats.tx_frames;
    return true;
  }

  int recv(Frame* out, int max, int64_t timeout_ns, std::string* err) override {
    if (closed_) return 0;
    int n = read_ready(out, max);
    if (n > 0 || timeout_ns == 0) return n;
    int64_t deadline = timeout_ns < 0 ? -1 : monotonic_ns() + timeout_ns;
    while (true) {
      int64_t left = deadline < 0 ? -1 : std::max<int64_t>(0, deadline - monotonic_ns());
      epoll_event ev[16];
      int k = epoll_wait_ns(ep_, ev, 16, left);
      if (k < 0 && errno != EINTR) {
        *err = errstr("ieds_local: epoll_wait");
        return -1;
      }
      bool woken = false;
      for (int i = 0; i < k; ++i)
        if (ev[i].data.fd == wake_) woken = true;
      if (woken) {
        uint64_t v;
        while (read(wake_, &v, 8) == 8) {
        }
      }
      n = read_ready(out, max);
      if (n > 0 || woken || closed_) return n;
      if (deadline >= 0 && monotonic_ns() >= deadline) return 0;
    }
  }

  void wake() override {
    uint64_t one = 1;
    if (wake_ >= 0) (void)!write(wake_, &one, 8);
  }

  void close() override {
    if (closed_) return;
    closed_ = true;
    for (auto& [name, sock] : peers_) ::close(sock);
    peers_.clear();
    for (int c : incoming_) ::close(c);
    incoming_.clear();
    if (listener_ >= 0) ::close(listener_);
    listener_ = -1;
    if (ep_ >= 0) ::close(ep_);
    ep_ = -1;
    if (wake_ >= 0) ::close(wake_);
    wake_ = -1;
    unlink(path_.c_str());
    rmdir(dir_.c_str());  // fails while other members are there: fine
  }

 private:
  void add_epoll(int fd) {
    epoll_event ev{};
    ev.events = EPOLLIN | EPOLLRDHUP;
    ev.data.fd = fd;
    epoll_ctl(ep_, EPOLL_CTL_ADD, fd, &ev);
  }

  void accept_new() {
    while (true) {
      int c = accept4(listener_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
      if (c < 0) return;
      incoming_.push_back(c);
      add_epoll(c);
    }
  }

  void drop_incoming(int c) {
    epoll_ctl(ep_, EPOLL_CTL_DEL, c, nullptr);
    ::close(c);
    incoming_.erase(std::remove(incoming_.begin(), incoming_.end(), c), incoming_.end());
  }

  // Read what waits on the connections: one datagram per sender in turn, so each sender's
  // order holds, starting with the next sender on every call (round robin).
  int read_ready(Frame* out, int max) {
    accept_new();
    int n = 0;
    if (incoming_.empty()) return 0;
    std::vector<int> ready(incoming_);
    size_t start = rr_++ % ready.size();
    std::rotate(ready.begin(), ready.begin() + start, ready.end());
    int64_t mono = monotonic_ns();
    double wall = wall_s();
    while (!ready.empty() && n < max) {
      for (size_t i = 0; i < ready.size() && n < max;) {
        int c = ready[i];
        uint8_t buf[kHeader + kMaxData + 8];
        ssize_t len = ::recv(c, buf, sizeof(buf), MSG_DONTWAIT);
        if (len < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
          ready.erase(ready.begin() + i);
          continue;
        }
        if (len <= 0) {  // the sender shut its bus down
          ready.erase(ready.begin() + i);
          drop_incoming(c);
          continue;
        }
        ++i;
        if (len < kHeader || buf[0] != kWireVersion) {
          ++stats.rx_invalid;
          continue;
        }
        int data_len = static_cast<int>(len) - kHeader;
        uint8_t flags = buf[1];
        bool is_fd = flags & kFd;
        if (data_len > (is_fd ? 64 : 8)) {
          ++stats.rx_invalid;
          continue;
        }
        if (is_fd && !fd_) {
          ++stats.rx_fd_dropped;
          continue;
        }
        Frame& f = out[n++];
        f.flags = flags & 0x3F;
        f.len = static_cast<uint8_t>(data_len);
        std::memcpy(&f.id, buf + 4, 4);
        std::memcpy(f.data.data(), buf + kHeader, data_len);
        f.mono_ns = mono;
        f.wall_s = wall;
        ++stats.rx_frames;
      }
    }
    return n;
  }

  void refresh_peers() {
    // the channel directory at most every kRefreshNs (a member that joins hears the frames
    // from then on, as on a real bus a node that powers up): one stat per send was 1-2 us of
    // every frame
    int64_t mono = monotonic_ns();
    if (mono - last_refresh_ns_ < kRefreshNs) return;
    last_refresh_ns_ = mono;
    struct stat st;
    if (stat(dir_.c_str(), &st) != 0) return;
    int64_t mtime = static_cast<int64_t>(st.st_mtim.tv_sec) * 1000000000LL + st.st_mtim.tv_nsec;
    int64_t now = static_cast<int64_t>(wall_s() * 1e9);
    bool recent = now - mtime < kRecentChangeNs;
    if (mtime == dir_mtime_ && !recent) return;
    dir_mtime_ = mtime;
    std::set<std::string> names;
    if (DIR* d = opendir(dir_.c_str())) {
      while (dirent* e = readdir(d)) {
        std::string n = e->d_name;
        if (n.size() > 5 && n.compare(n.size() - 5, 5, ".sock") == 0 && n != name_)
          names.insert(n);
      }
      closedir(d);
    }
    for (auto it = peers_.begin(); it != peers_.end();) {
      if (!names.count(it->first)) {
        ::close(it->second);
        it = peers_.erase(it);
      } else {
        ++it;
      }
    }
    for (const auto& n : names) {
      if (peers_.count(n)) continue;
      int c = socket(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0);
      if (c < 0) continue;
      setsockopt(c, SOL_SOCKET, SO_SNDBUF, &sndbuf_, sizeof(sndbuf_));
      sockaddr_un addr{};
      addr.sun_family = AF_UNIX;
      std::string p = dir_ + "/" + n;
      std::strncpy(addr.sun_path, p.c_str(), sizeof(addr.sun_path) - 1);
      if (connect(c, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
        if (errno == ECONNREFUSED) unlink(p.c_str());  // a socket file nobody listens on
        ::close(c);
        continue;
      }
      shutdown(c, SHUT_RD);
      fcntl(c, F_SETFL, fcntl(c, F_GETFL) | O_NONBLOCK);
      peers_[n] = c;
    }
  }

  std::string channel_, dir_, name_, path_;
  bool fd_;
  int sndbuf_;
  uint32_t sender_id_ = 0;
  int listener_ = -1, ep_ = -1, wake_ = -1;
  std::vector<int> incoming_;
  std::map<std::string, int> peers_;
  int64_t dir_mtime_ = -1;
  int64_t last_refresh_ns_ = INT64_MIN / 2;
  static constexpr int64_t kRefreshNs = 2000000;
  size_t rr_ = 0;
  bool closed_ = false;
};

// ---- SocketCAN ----------------------------------------------------------------------------

class SocketCanTransport : public Transport {
 public:
  SocketCanTransport(const std::string& ifname, bool fd) : ifname_(ifname), fd_(fd) {
    sock_ = socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK | SOCK_CLOEXEC, CAN_RAW);
    if (sock_ < 0) throw std::runtime_error(errstr("socketcan " + ifname + ": socket"));
    int on = 1;
    if (fd && setsockopt(sock_, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &on, sizeof(on)) != 0) {
      std::string e = errstr("socketcan " + ifname + ": CAN FD frames");
      ::close(sock_);
      throw std::runtime_error(e);
    }
    can_err_mask_t mask = CAN_ERR_MASK;
    setsockopt(sock_, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &mask, sizeof(mask));
    setsockopt(sock_, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof(on));
    ifreq ifr{};
    std::strncpy(ifr.ifr_name, ifname.c_str(), IFNAMSIZ - 1);
    if (ioctl(sock_, SIOCGIFINDEX, &ifr) != 0) {
      std::string e = errstr("socketcan: no interface " + ifname);
      ::close(sock_);
      throw std::runtime_error(e);
    }
    sockaddr_can addr{};
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(sock_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
      std::string e = errstr("socketcan " + ifname + ": bind");
      ::close(sock_);
      throw std::runtime_error(e);
    }
    ep_ = epoll_create1(EPOLL_CLOEXEC);
    wake_ = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    for (int f : {sock_, wake_}) {
      epoll_event ev{};
      ev.events = EPOLLIN;
      ev.data.fd = f;
      epoll_ctl(ep_, EPOLL_CTL_ADD, f, &ev);
    }
  }
  ~SocketCanTransport() override { close(); }
  bool fd_capable() const override { return fd_; }
  std::string describe() const override { return "socketcan:" + ifname_; }

  bool send(const Frame& f, std::string* err) override {
    canfd_frame cf{};
    cf.can_id = f.id;
    if (f.flags & kExtended) cf.can_id |= CAN_EFF_FLAG;
    if (f.flags & kRemote) cf.can_id |= CAN_RTR_FLAG;
    if (f.flags & kError) cf.can_id |= CAN_ERR_FLAG;
    cf.len = f.len;
    std::memcpy(cf.data, f.data.data(), f.len);
    size_t size = CAN_MTU;
    if (f.flags & kFd) {
      if (!fd_) {
        *err = "socketcan " + ifname_ + ": CAN FD frame on a classic interface";
        return false;
      }
      size = CANFD_MTU;
      if (f.flags & kBrs) cf.flags |= CANFD_BRS;
      if (f.flags & kEsi) cf.flags |= CANFD_ESI;
    }
    ssize_t n = write(sock_, &cf, size);
    if (n < 0) {
      if (errno == EAGAIN || errno == ENOBUFS) {
        ++stats.tx_dropped;
        return true;
      }
      ++stats.tx_errors;
      *err = errstr("socketcan " + ifname_ + ": write");
      return false;
    }
    ++stats.tx_frames;
    return true;
  }

  int recv(Frame* out, int max, int64_t timeout_ns, std::string* err) override {
    int n = read_ready(out, max, err);
    if (n != 0 || timeout_ns == 0) return n;
    epoll_event ev[4];
    int k = epoll_wait_ns(ep_, ev, 4, timeout_ns);
    if (k < 0 && errno != EINTR) {
      *err = errstr("socketcan: epoll_wait");
      return -1;
    }
    uint64_t v;
    while (read(wake_, &v, 8) == 8) {
    }
    return read_ready(out, max, err);
  }

  void wake() override {
    uint64_t one = 1;
    if (wake_ >= 0) (void)!write(wake_, &one, 8);
  }
  void close() override {
    for (int* f : {&sock_, &ep_, &wake_})
      if (*f >= 0) {
        ::close(*f);
        *f = -1;
      }
  }

 private:
  int read_ready(Frame* out, int max, std::string* err) {
    int n = 0;
    while (n < max) {
      canfd_frame cf{};
      iovec iov{&cf, sizeof(cf)};
      char ctrl[CMSG_SPACE(sizeof(timespec))];
      msghdr msg{};
      msg.msg_iov = &iov;
      msg.msg_iovlen = 1;
      msg.msg_control = ctrl;
      msg.msg_controllen = sizeof(ctrl);
      ssize_t len = recvmsg(sock_, &msg, MSG_DONTWAIT);
      if (len < 0) {
        if (errno == EAGAIN || errno == EWOULDBLOCK) break;
        *err = errstr("socketcan " + ifname_ + ": recvmsg");
        return n ? n : -1;
      }
      Frame& f = out[n];
      f.flags = 0;
      if (len == CANFD_MTU) {
        f.flags |= kFd;
        if (cf.flags & CANFD_BRS) f.flags |= kBrs;
        if (cf.flags & CANFD_ESI) f.flags |= kEsi;
      } else if (len != CAN_MTU) {
        ++stats.rx_invalid;
        continue;
      }
      if (cf.can_id & CAN_ERR_FLAG) {
        f.flags |= kError;
        f.id = cf.can_id & CAN_ERR_MASK;
      } else if (cf.can_id & CAN_EFF_FLAG) {
        f.flags |= kExtended;
        f.id = cf.can_id & CAN_EFF_MASK;
      } else {
        f.id = cf.can_id & CAN_SFF_MASK;
      }
      if (cf.can_id & CAN_RTR_FLAG) f.flags |= kRemote;
      f.len = std::min<uint8_t>(cf.len, kMaxData);
      std::memcpy(f.data.data(), cf.data, f.len);
      f.mono_ns = monotonic_ns();
      f.wall_s = wall_s();
      for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c; c = CMSG_NXTHDR(&msg, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) {
          timespec ts;
          std::memcpy(&ts, CMSG_DATA(c), sizeof(ts));
          f.wall_s = ts.tv_sec + ts.tv_nsec * 1e-9;  // the kernel's receive stamp
        }
      }
      ++stats.rx_frames;
      ++n;
    }
    return n;
  }

  std::string ifname_;
  bool fd_;
  int sock_ = -1, ep_ = -1, wake_ = -1;
};

// ---- loopback -----------------------------------------------------------------------------

class LoopbackTransport : public Transport {
 public:
  explicit LoopbackTransport(std::shared_ptr<LoopbackHub> hub)
      : hub_(std::move(hub)), me_(hub_->join()) {}
  ~LoopbackTransport() override { close(); }
  bool fd_capable() const override { return true; }
  std::string describe() const override { return "loopback"; }

  bool send(const Frame& f, std::string* err) override {
    if (me_->closed) {
      *err = "loopback: bus is shut down";
      return false;
    }
    Frame g = f;
    g.wall_s = wall_s();  // as python-can's virtual bus: the send time
    g.flags &= static_cast<uint8_t>(~kTx);
    hub_->broadcast(me_.get(), g);
    ++stats.tx_frames;
    return true;
  }

  int recv(Frame* out, int max, int64_t timeout_ns, std::string*) override {
    std::unique_lock<std::mutex> lk(me_->mu);
    if (me_->queue.empty() && timeout_ns != 0 && !me_->woken && !me_->closed) {
      auto pred = [&] { return !me_->queue.empty() || me_->woken || me_->closed; };
      if (timeout_ns < 0)
        me_->cv.wait(lk, pred);
      else
        me_->cv.wait_for(lk, std::chrono::nanoseconds(timeout_ns), pred);
    }
    me_->woken = false;
    int n = 0;
    int64_t mono = monotonic_ns();
    while (n < max && !me_->queue.empty()) {
      out[n] = me_->queue.front();
      out[n].mono_ns = mono;
      me_->queue.pop_front();
      ++n;
    }
    stats.rx_frames += n;
    return n;
  }

  void wake() override {
    std::lock_guard<std::mutex> lk(me_->mu);
    me_->woken = true;
    me_->cv.notify_all();
  }
  void close() override {
    if (!me_) return;
    {
      std::lock_guard<std::mutex> lk(me_->mu);
      if (me_->closed) return;
      me_->closed = true;
      me_->cv.notify_all();
    }
    hub_->leave(me_);
  }

 private:
  std::shared_ptr<LoopbackHub> hub_;
  std::shared_ptr<LoopbackHub::Member> me_;
};

}  // namespace

std::shared_ptr<LoopbackHub::Member> LoopbackHub::join() {
  auto m = std::make_shared<Member>();
  std::lock_guard<std::mutex> lk(mu_);
  members_.push_back(m);
  return m;
}

void LoopbackHub::leave(const std::shared_ptr<Member>& m) {
  std::lock_guard<std::mutex> lk(mu_);
  members_.erase(std::remove(members_.begin(), members_.end(), m), members_.end());
}

void LoopbackHub::broadcast(const Member* from, const Frame& f) {
  std::lock_guard<std::mutex> lk(mu_);
  for (auto& m : members_) {
    if (m.get() == from) continue;
    std::lock_guard<std::mutex> mk(m->mu);
    if (m->queue.size() >= 65536) continue;  // a member that never reads: drop
    m->queue.push_back(f);
    m->cv.notify_one();
  }
}

std::unique_ptr<Transport> open_local(const std::string& channel, const std::string& directory,
                                      bool fd, int send_buffer_bytes) {
  return std::make_unique<LocalTransport>(channel, directory, fd, send_buffer_bytes);
}

std::unique_ptr<Transport> open_socketcan(const std::string& ifname, bool fd) {
  return std::make_unique<SocketCanTransport>(ifname, fd);
}

std::unique_ptr<Transport> open_loopback(const std::shared_ptr<LoopbackHub>& hub) {
  return std::make_unique<LoopbackTransport>(hub);
}

}  // namespace canio
