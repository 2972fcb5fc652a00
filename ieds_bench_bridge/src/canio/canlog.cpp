// BLF and ASC writers (canlog.hpp), following python-can 4's BLFWriter and ASCWriter byte for
// byte where it matters to readers: object layouts, the 128 KiB zlib containers, padding.
#include "canlog.hpp"

#include <zlib.h>

#include <cmath>
#include <cstring>
#include <ctime>
#include <stdexcept>

namespace canio {

namespace {

constexpr size_t kMaxContainer = 128 * 1024;
constexpr uint32_t kCanMessage = 1, kLogContainer = 10, kCanErrorExt = 73, kCanFdMessage = 100;
constexpr uint32_t kCanMsgExt = 0x80000000u;
constexpr uint8_t kDir = 0x1, kRemoteFlag = 0x80, kEdl = 0x1, kBrsFlag = 0x2, kEsiFlag = 0x4;
constexpr int kFdDlc[16] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64};

int len2dlc(int n) {
  if (n <= 8) return n;
  for (int d = 0; d < 16; ++d)
    if (kFdDlc[d] >= n) return d;
  return 15;
}

template <typename T>
void put(std::vector<uint8_t>& b, T v) {
  uint8_t tmp[sizeof(T)];
  std::memcpy(tmp, &v, sizeof(T));
  b.insert(b.end(), tmp, tmp + sizeof(T));
}

void systemtime(double ts, uint16_t out[8]) {
  std::memset(out, 0, 16);
  if (!(ts >= 631152000.0)) return;  // probably not a Unix time
  double r = std::round(ts * 1000.0) / 1000.0;
  time_t sec = static_cast<time_t>(std::floor(r));
  int ms = static_cast<int>(std::llround((r - std::floor(r)) * 1000.0)) % 1000;
  tm t;
  gmtime_r(&sec, &t);
  out[0] = static_cast<uint16_t>(t.tm_year + 1900);
  out[1] = static_cast<uint16_t>(t.tm_mon + 1);
  out[2] = static_cast<uint16_t>(t.tm_wday);  // Sunday = 0, as isoweekday() % 7
  out[3] = static_cast<uint16_t>(t.tm_mday);
  out[4] = static_cast<uint16_t>(t.tm_hour);
  out[5] = static_cast<uint16_t>(t.tm_min);
  out[6] = static_cast<uint16_t>(t.tm_sec);
  out[7] = static_cast<uint16_t>(ms);
}

}  // namespace

CanLog::CanLog(const std::string& path) : path_(path) {
  auto ends = [&](const char* s) {
    size_t n = std::strlen(s);
    if (path.size() < n) return false;
    for (size_t i = 0; i < n; ++i)
      if (std::tolower(static_cast<unsigned char>(path[path.size() - n + i])) != s[i])
        return false;
    return true;
  };
  if (ends(".blf"))
    blf_ = true;
  else if (ends(".asc"))
    blf_ = false;
  else
    throw std::runtime_error("CAN log " + path + ": use a .asc or .blf file");
  file_ = std::fopen(path.c_str(), blf_ ? "wb" : "w");
  if (!file_) throw std::runtime_error("CAN log " + path + ": " + std::strerror(errno));
  if (blf_) {
    blf_header(144);
  } else {
    // the header line of ASCWriter: the local start time
    time_t now = time(nullptr);
    tm t;
    localtime_r(&now, &t);
    char buf[64];
    strftime(buf, sizeof buf, "%a %b %d %H:%M:%S", &t);
    char year[8];
    strftime(year, sizeof year, "%Y", &t);
    std::fprintf(file_, "date %s.%d %s\nbase hex  timestamps absolute\ninternal events logged\n",
                 buf, 0, year);
  }
  thread_ = std::thread([this] { run(); });
}

CanLog::~CanLog() { stop(); }

void CanLog::push(const Frame& f) {
  std::lock_guard<std::mutex> lk(mu_);
  if (stopping_) return;
  pending_.push_back(f);
  if (pending_.size() >= 4096) cv_.notify_one();
}

void CanLog::run() {
  std::vector<Frame> batch;
  while (true) {
    {
      std::unique_lock<std::mutex> lk(mu_);
      cv_.wait_for(lk, std::chrono::milliseconds(50),
                   [&] { return stopping_ || pending_.size() >= 4096; });
      batch.swap(pending_);
      if (stopping_ && batch.empty()) break;
    }
    write_frames(batch);
    batch.clear();
  }
}

void CanLog::write_frames(const std::vector<Frame>& frames) {
  for (const Frame& f : frames) {
    if (blf_) {
      uint16_t channel = 1;  // one bus per log
      uint32_t arb = f.id | ((f.flags & kExtended) ? kCanMsgExt : 0);
      uint8_t flags = (f.flags & kRemote) ? kRemoteFlag : 0;
      if (f.flags & kTx) flags |= kDir;
      std::vector<uint8_t> d;
      if (f.flags & kError) {
        put<uint16_t>(d, channel);
        put<uint16_t>(d, 0);
        put<uint32_t>(d, 0);
        d.push_back(0);
        d.push_back(0);
        d.push_back(static_cast<uint8_t>(len2dlc(f.len)));
        d.push_back(0);
        put<uint32_t>(d, 0);
        put<uint32_t>(d, arb);
        put<uint16_t>(d, 0);
        d.push_back(0);
        d.push_back(0);
        for (int i = 0; i < 8; ++i) d.push_back(i < f.len ? f.data[i] : 0);
        blf_object(kCanErrorExt, d.data(), d.size(), f.wall_s);
      } else if (f.flags & kFd) {
        uint8_t fd_flags = kEdl;
        if (f.flags & kBrs) fd_flags |= kBrsFlag;
        if (f.flags & kEsi) fd_flags |= kEsiFlag;
        put<uint16_t>(d, channel);
        d.push_back(flags);
        d.push_back(static_cast<uint8_t>(len2dlc(f.len)));
        put<uint32_t>(d, arb);
        put<uint32_t>(d, 0);  // frame length
        d.push_back(0);       // bit count
        d.push_back(fd_flags);
        d.push_back(f.len);
        for (int i = 0; i < 5; ++i) d.push_back(0);
        for (int i = 0; i < 64; ++i) d.push_back(i < f.len ? f.data[i] : 0);
        blf_object(kCanFdMessage, d.data(), d.size(), f.wall_s);
      } else {
        put<uint16_t>(d, channel);
        d.push_back(flags);
        d.push_back(f.len);
        put<uint32_t>(d, arb);
        for (int i = 0; i < 8; ++i) d.push_back(i < f.len ? f.data[i] : 0);
        blf_object(kCanMessage, d.data(), d.size(), f.wall_s);
      }
    } else {
      asc_frame(f);
    }
    ++frames_;
  }
  if (file_ && std::fflush(file_) != 0) ++errors_;
}

void CanLog::blf_object(uint32_t type, const uint8_t* data, size_t n, double ts) {
  if (!have_start_) {
    start_ts_ = std::trunc(ts * 1000.0) / 1000.0;  // python-can: int(ts * 1000) / 1000
    have_start_ = true;
  }
  stop_ts_ = ts;
  int64_t rel = static_cast<int64_t>((ts - start_ts_) * 1e9);
  if (rel < 0) rel = 0;
  uint32_t header_size = 16 + 16;
  uint32_t obj_size = header_size + static_cast<uint32_t>(n);
  buffer_.insert(buffer_.end(), {'L', 'O', 'B', 'J'});
  put<uint16_t>(buffer_, static_cast<uint16_t>(header_size));
  put<uint16_t>(buffer_, 1);
  put<uint32_t>(buffer_, obj_size);
  put<uint32_t>(buffer_, type);
  put<uint32_t>(buffer_, 2);  // TIME_ONE_NANS
  put<uint16_t>(buffer_, 0);
  put<uint16_t>(buffer_, 0);
  put<uint64_t>(buffer_, static_cast<uint64_t>(rel));
  buffer_.insert(buffer_.end(), data, data + n);
  size_t pad = n % 4;  // python-can pads len(data) % 4 bytes
  buffer_.insert(buffer_.end(), pad, 0);
  ++object_count_;
  if (buffer_.size() >= kMaxContainer) blf_flush_container();
}

void CanLog::blf_flush_container() {
  if (buffer_.empty() || !file_) return;
  size_t take = std::min(buffer_.size(), kMaxContainer);
  uLongf bound = compressBound(static_cast<uLong>(take));
  std::vector<uint8_t> z(bound);
  if (compress2(z.data(), &bound, buffer_.data(), static_cast<uLong>(take),
                Z_BEST_SPEED) != Z_OK) {  // written while the loop runs: speed over size
    ++errors_;
    buffer_.erase(buffer_.begin(), buffer_.begin() + take);
    return;
  }
  std::vector<uint8_t> h;
  uint32_t obj_size = 16 + 16 + static_cast<uint32_t>(bound);
  h.insert(h.end(), {'L', 'O', 'B', 'J'});
  put<uint16_t>(h, 16);
  put<uint16_t>(h, 1);
  put<uint32_t>(h, obj_size);
  put<uint32_t>(h, kLogContainer);
  put<uint16_t>(h, 2);  // ZLIB_DEFLATE
  for (int i = 0; i < 6; ++i) h.push_back(0);
  put<uint32_t>(h, static_cast<uint32_t>(take));
  for (int i = 0; i < 4; ++i) h.push_back(0);
  bool ok = std::fwrite(h.data(), 1, h.size(), file_) == h.size() &&
            std::fwrite(z.data(), 1, bound, file_) == bound;
  static const uint8_t zeros[4] = {0, 0, 0, 0};
  ok = ok && std::fwrite(zeros, 1, obj_size % 4, file_) == obj_size % 4;
  if (!ok) ++errors_;
  uncompressed_size_ += 16 + 16 + take;
  buffer_.erase(buffer_.begin(), buffer_.begin() + take);
}

void CanLog::blf_header(uint64_t filesize) {
  std::vector<uint8_t> h;
  h.insert(h.end(), {'L', 'O', 'G', 'G'});
  put<uint32_t>(h, 144);
  for (uint8_t b : {5, 0, 0, 0, 2, 6, 8, 1}) h.push_back(b);
  put<uint64_t>(h, filesize);
  put<uint64_t>(h, uncompressed_size_);
  put<uint32_t>(h, object_count_);
  put<uint32_t>(h, 0);
  uint16_t st[8];
  systemtime(have_start_ ? start_ts_ : 0.0, st);
  for (uint16_t v : st) put<uint16_t>(h, v);
  systemtime(have_start_ ? stop_ts_ : 0.0, st);
  for (uint16_t v : st) put<uint16_t>(h, v);
  h.resize(144, 0);
  if (std::fwrite(h.data(), 1, h.size(), file_) != h.size()) ++errors_;
}

void CanLog::asc_frame(const Frame& f) {
  if (!asc_header_) {
    asc_started_ = f.wall_s;
    time_t sec = static_cast<time_t>(f.wall_s);
    tm t;
    localtime_r(&sec, &t);
    char buf[64], year[8];
    strftime(buf, sizeof buf, "%a %b %d %H:%M:%S", &t);
    strftime(year, sizeof year, "%Y", &t);
    int ms = static_cast<int>((f.wall_s - std::floor(f.wall_s)) * 1000.0) % 1000;
    std::fprintf(file_, "Begin Triggerblock %s.%d %s\n% 9.6f Start of measurement\n", buf, ms,
                 year, 0.0);
    asc_header_ = true;
  }
  double ts = f.wall_s >= asc_started_ ? f.wall_s - asc_started_ : f.wall_s;
  const char* dir = (f.flags & kTx) ? "Tx" : "Rx";
  char id[16];
  std::snprintf(id, sizeof id, (f.flags & kExtended) ? "%Xx" : "%X", f.id);
  std::string data;
  char hex[4];
  for (int i = 0; i < f.len; ++i) {
    std::snprintf(hex, sizeof hex, i ? " %02X" : "%02X", f.data[i]);
    data += hex;
  }
  if (f.flags & kError) {
    std::fprintf(file_, "% 9.6f 1  ErrorFrame\n", ts);
  } else if (f.flags & kFd) {
    int flags = 1 << 12;
    if (f.flags & kBrs) flags |= 1 << 13;
    if (f.flags & kEsi) flags |= 1 << 14;
    std::fprintf(file_,
                 "% 9.6f CANFD %3d %-4s %8s  %32s %d %d %x %2d %s %8d %4d %8X %8d %8d %8d %8d %8d\n",
                 ts, 1, dir, id, "", (f.flags & kBrs) ? 1 : 0, (f.flags & kEsi) ? 1 : 0,
                 len2dlc(f.len), f.len, data.c_str(), 0, 0, flags, 0, 0, 0, 0, 0);
  } else if (f.flags & kRemote) {
    std::fprintf(file_, "% 9.6f 1  %-15s %-4s r %x \n", ts, id, dir, f.len);
  } else {
    std::fprintf(file_, "% 9.6f 1  %-15s %-4s d %x %s\n", ts, id, dir, f.len, data.c_str());
  }
}

void CanLog::stop() {
  {
    std::lock_guard<std::mutex> lk(mu_);
    if (stopped_) return;
    stopping_ = true;
    cv_.notify_all();
  }
  if (thread_.joinable()) thread_.join();
  {
    std::lock_guard<std::mutex> lk(mu_);
    if (!pending_.empty()) {
      std::vector<Frame> rest;
      rest.swap(pending_);
      write_frames(rest);
    }
    stopped_ = true;
  }
  if (!file_) return;
  if (blf_) {
    while (!buffer_.empty()) blf_flush_container();
    long size = std::ftell(file_);
    std::fseek(file_, 0, SEEK_SET);
    blf_header(static_cast<uint64_t>(size));
  } else {
    std::fprintf(file_, "End TriggerBlock\n");
  }
  if (std::fclose(file_) != 0) ++errors_;
  file_ = nullptr;
}

}  // namespace canio
