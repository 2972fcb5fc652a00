// CAN log of the compiled path: every frame sent and received, written by a thread of its own
// as Vector BLF (zlib containers) or ASC, in python-can's layout, so can.LogReader, CANalyzer
// and the project's tools read it like the Python path's log.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "canio.hpp"

namespace canio {

class CanLog {
 public:
  // path ends in .blf or .asc; throws std::runtime_error if it cannot be opened.
  explicit CanLog(const std::string& path);
  ~CanLog();
  void push(const Frame& f);  // any thread; never blocks on the file
  void stop();                // flush, finish the file (idempotent)
  uint64_t frames() const { return frames_.load(); }
  uint64_t errors() const { return errors_.load(); }
  std::string path() const { return path_; }

 private:
  void run();
  void write_frames(const std::vector<Frame>& frames);
  void blf_object(uint32_t type, const uint8_t* data, size_t n, double ts);
  void blf_flush_container();
  void blf_header(uint64_t filesize);
  void asc_frame(const Frame& f);

  std::string path_;
  bool blf_ = true;
  FILE* file_ = nullptr;
  std::mutex mu_;
  std::condition_variable cv_;
  std::vector<Frame> pending_;
  bool stopping_ = false;
  bool stopped_ = false;
  std::thread thread_;
  std::atomic<uint64_t> frames_{0}, errors_{0};
  // BLF state
  std::vector<uint8_t> buffer_;
  uint64_t uncompressed_size_ = 144;
  uint32_t object_count_ = 0;
  bool have_start_ = false;
  double start_ts_ = 0.0, stop_ts_ = 0.0;
  // ASC state
  bool asc_header_ = false;
  double asc_started_ = 0.0;
};

}  // namespace canio
