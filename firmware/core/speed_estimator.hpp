// Wheel speed from the cumulative quadrature count, sampled once per control period.
//
// Why not count delta per period: at 2800 counts/rev and 200 Hz a wheel at 1 rad/s moves 2.2
// counts per period, so a one-period difference would be off by up to 45 %. Instead each estimate
// spans from the newest count change back to an earlier count change (M/T method):
// - Both ends are samples where the count changed. At low speed, where a tick arrives less than
//   once a period, that puts both ends within one period after a tick, so the only error is that
//   sampling delay, relative to the window length.
// - The window reaches back until it holds kMinWindowCounts counts (count quantisation then stays
//   below 1/kMinWindowCounts), but never past kMaxWindowUs (which bounds the lag at low speed) and
//   always at least to the previous change. At high speed it is one period: no added lag there.
// - Between changes the last estimate is held but capped at one count per time since the newest
//   change (no tick for that long means the wheel is at most that fast), so a stopping wheel's
//   reading falls as 1/t; after kStopTimeoutUs without a change it reads exactly 0, and the next
//   change, with nothing recent to span back to, starts the history afresh (still reading 0).
// On the simulated encoder (test_control.cpp) that gives errors within 3.2 % from 0.5 to 30 rad/s
// and 4.7 % at 0.2 rad/s, and a stopped wheel reads below 0.1 rad/s after 25 ms and 0 after
// 100 ms. The history costs 256 bytes per wheel.
// Count differences are taken modulo 2^32, so the count may wrap. Times are kept as the low
// 32 bits of now_us: every difference used is within a window or a stop timeout.
#pragma once

#include <stdint.h>

#include "core/control_math.hpp"

namespace floorloop::firmware {

class SpeedEstimator {
 public:
  void configure(float counts_per_rev) {
    rad_per_count_ = counts_per_rev > 0.0f ? kTwoPi / counts_per_rev : 0.0f;
  }

  // Starts measuring from this sample; reads 0 until the count changes.
  void reset(int32_t count, uint64_t now_us) {
    restart_history(count, static_cast<uint32_t>(now_us));
    speed_at_change_rad_s_ = 0.0f;
    speed_rad_s_ = 0.0f;
    stopped_ = false;
  }

  float update(int32_t count, uint64_t now_us) {
    if (stored_ == 0) {
      reset(count, now_us);
      return speed_rad_s_;
    }
    const uint32_t now = static_cast<uint32_t>(now_us);
    const CountChange& newest = changes_[newest_];
    const uint32_t since_change_us = now - newest.time_us;
    if (since_change_us == 0) {
      // The clock has not advanced: nothing new to measure.
    } else if (count == newest.count) {
      hold_or_decay(since_change_us);
    } else if (stopped_) {
      // The previous change is too old to span; measure from this one on.
      restart_history(count, now);
      stopped_ = false;
    } else {
      push(count, now);
      speed_at_change_rad_s_ = window_speed_rad_s(count, now);
      speed_rad_s_ = speed_at_change_rad_s_;
    }
    return speed_rad_s_;
  }

  float speed_rad_s() const { return speed_rad_s_; }

 private:
  struct CountChange {
    int32_t count;
    uint32_t time_us;
  };

  static constexpr int kHistory = 32;
  static constexpr int32_t kMinWindowCounts = 32;
  static constexpr uint32_t kMaxWindowUs = 150000;
  // Also the slowest speed that reads nonzero: one count per 100 ms, 0.022 rad/s at 2800 counts.
  static constexpr uint32_t kStopTimeoutUs = 100000;

  static int32_t counts_between(int32_t later, int32_t earlier) {
    return static_cast<int32_t>(static_cast<uint32_t>(later) - static_cast<uint32_t>(earlier));
  }
  static float seconds(uint32_t us) { return static_cast<float>(us) * 1e-6f; }

  int older(int age) const { return (newest_ + kHistory - age) % kHistory; }

  void restart_history(int32_t count, uint32_t now) {
    stored_ = 0;
    push(count, now);
  }

  void push(int32_t count, uint32_t now) {
    newest_ = (newest_ + 1) % kHistory;
    changes_[newest_] = CountChange{count, now};
    if (stored_ < kHistory) ++stored_;
  }

  void hold_or_decay(uint32_t since_change_us) {
    if (stopped_ || since_change_us >= kStopTimeoutUs) {
      stopped_ = true;
      speed_at_change_rad_s_ = 0.0f;
      speed_rad_s_ = 0.0f;
      return;
    }
    const float bound_rad_s = rad_per_count_ / seconds(since_change_us);
    speed_rad_s_ = clamp(speed_at_change_rad_s_, -bound_rad_s, bound_rad_s);
  }

  // The newest change (count, now) is already pushed.
  float window_speed_rad_s(int32_t count, uint32_t now) const {
    int start = older(1);
    for (int age = 2; age < stored_; ++age) {
      const int32_t spanned = counts_between(count, changes_[start].count);
      if (spanned >= kMinWindowCounts || spanned <= -kMinWindowCounts) break;
      const int candidate = older(age);
      if (now - changes_[candidate].time_us > kMaxWindowUs) break;
      start = candidate;
    }
    const float counts = static_cast<float>(counts_between(count, changes_[start].count));
    return counts * rad_per_count_ / seconds(now - changes_[start].time_us);
  }

  float rad_per_count_ = 0.0f;
  CountChange changes_[kHistory] = {};
  int newest_ = 0;  // index of the newest change in changes_
  int stored_ = 0;  // changes held, up to kHistory
  float speed_at_change_rad_s_ = 0.0f;
  float speed_rad_s_ = 0.0f;
  bool stopped_ = false;  // no change for kStopTimeoutUs: the history is too old to span
};

}  // namespace floorloop::firmware
