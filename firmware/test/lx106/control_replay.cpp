// Replays the firmware's wheel-control step over a deterministic input sequence
// and prints a hash of every output, so that the x86-64 build and the ESP8266
// (Xtensa lx106, under QEMU) build can be compared bit for bit.
//
// The same source builds for both: on lx106 (__XTENSA__) it prints through
// semihosting (semihost.h), natively through stdio.
//
// Inputs, one control step each: encoder counts of both wheels, a timestamp in
// microseconds (dt jittered 4000..6000 us, crossing 2^32 us on the way) and a
// twist command that changes every 100 steps. They come from an integer-only
// generator (LCG) and an integer wheel plant driven by the commanded twist, not
// by the controller's output: the sequence is the same whatever the floats do,
// like a recording. The plant includes noise and stalled-wheel segments so the
// PID integrator and limits get exercised.
//
// Each control step: SpeedEstimator::update per wheel, twist_to_wheel_speeds,
// WheelSpeedController::step per wheel, Odometry::update. Outputs: both
// measured speeds, both wheel targets, both ramped setpoints, both duties, and
// the pose; FNV-1a 32 over their bit patterns (little-endian bytes).
//
// Output: key=value lines for run_qemu_test.py.
//
// Instruction counts (lx106 only), two independent ways:
// - CCOUNT: read before and after each step. Under qemu -icount shift=10 the
//   virtual clock advances exactly 1024 ns per instruction, and CCOUNT counts
//   that clock at the core's 40 MHz, so ticks / 40.96 = instructions. The
//   program also times a loop of known length (ccount.calib_*), so the runner
//   derives the ratio instead of assuming it.
// - Trace: the runner can log every executed instruction (-singlestep -d exec)
//   and count those between the replay_mark_begin()/replay_mark_end() calls.
// An empty measurement before the loop gives both methods their own overhead.
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "core/diff_drive.hpp"
#include "core/odometry.hpp"
#include "core/speed_estimator.hpp"
#include "core/wheel_pid.hpp"

#ifndef REPLAY_STEPS
#define REPLAY_STEPS 3000
#endif

// ------------------------------------------------------------------ printing
#if defined(__XTENSA__)
#include "semihost.h"
#define REPLAY_TARGET "lx106"
namespace {
void out_str(const char* s) { sh_puts(s); }
void out_hex(uint32_t v) { sh_put_hex32(v); }
void out_dec(uint32_t v) { sh_put_u32(v); }
}  // namespace
#else
#include <stdio.h>
#define REPLAY_TARGET "native"
namespace {
void out_str(const char* s) { fputs(s, stdout); }
void out_hex(uint32_t v) { printf("%08x", static_cast<unsigned>(v)); }
void out_dec(uint32_t v) { printf("%u", static_cast<unsigned>(v)); }
}  // namespace
#endif

// Trace markers. Empty, never inlined: the runner looks for their entry
// addresses in the lx106 instruction trace.
extern "C" __attribute__((noinline, used)) void replay_mark_begin(void) { __asm__ volatile(""); }
extern "C" __attribute__((noinline, used)) void replay_mark_end(void) { __asm__ volatile(""); }

namespace {
#if defined(__XTENSA__)
inline uint32_t cycle_count() {
  uint32_t c;
  __asm__ volatile("rsr.ccount %0" : "=r"(c));
  return c;
}

// CCOUNT ticks across `2 * loops + 1` instructions (mov, then addi + bnez per
// pass), minus the same for none; all in one asm block so that the compiler
// cannot put anything between the reads.
uint32_t calibration_ticks(uint32_t loops) {
  uint32_t t0, t1, t2, t3, scratch;
  __asm__ volatile(
      "rsr.ccount %0\n"
      "rsr.ccount %1\n"
      "rsr.ccount %2\n"
      "mov %4, %5\n"
      "1: addi %4, %4, -1\n"
      "bnez %4, 1b\n"
      "rsr.ccount %3\n"
      : "=&r"(t0), "=&r"(t1), "=&r"(t2), "=&r"(t3), "=&r"(scratch)
      : "r"(loops));
  return (t3 - t2) - (t1 - t0);
}
#else
inline uint32_t cycle_count() { return 0; }
uint32_t calibration_ticks(uint32_t) { return 0; }
#endif
}  // namespace

namespace {

namespace fw = floorloop::firmware;

// ------------------------------------------------------------ configuration
// The firmware's parameter defaults (protocol/messages.toml): 21.5 mm wheels, 110 mm wheelbase,
// 2800 counts per wheel turn, PID gains, 25 rad/s and 60 rad/s^2 limits.
constexpr int32_t kHalfTrackMm = 55;
constexpr int32_t kCountsPerRev = 2800;
constexpr int32_t kCircumferenceUm = 135088;  // 2 pi 21.5 mm, in um
constexpr int32_t kPlantTauUs = 60000;        // wheel speed lag of the plant
constexpr uint32_t kStepsPerCommand = 100;
constexpr uint64_t kStartUs = 0xffffffffull - 5000000ull;  // the 32-bit time wraps after ~1000 steps
constexpr int32_t kStartCountLeft = -1000;
constexpr int32_t kStartCountRight = 0x7fffffff - 20000;   // the right count wraps on the way

const fw::DriveGeometry kGeometry = {0.0215f, 0.11f};
const fw::PidGains kGains = {
    0.02f,   // kp
    0.3f,    // ki
    0.0f,    // kd
    0.032f,  // feedforward
    0.01f,   // derivative_filter_s
    0.08f,   // deadband_duty
    1.0f,    // output_limit_duty
};
constexpr float kMaxWheelSpeedRadS = 25.0f;
constexpr float kAccelLimitRadS2 = 60.0f;

// ------------------------------------------------------------------- inputs
struct Lcg {
  uint32_t state;
  uint32_t next() {
    state = state * 1664525u + 1013904223u;
    return state;
  }
  uint32_t below(uint32_t n) { return (next() >> 8) % n; }
  int32_t range(int32_t lo, int32_t hi) { return lo + static_cast<int32_t>(below(static_cast<uint32_t>(hi - lo + 1))); }
};

struct StepInput {
  int32_t count_left;
  int32_t count_right;
  uint64_t now_us;
  uint32_t dt_us;
  int32_t linear_mm_s;
  int32_t angular_mrad_s;
};

struct PlantWheel {
  int32_t speed_mcps;       // milli-counts per second
  int64_t position_ucount;  // micro-counts

  void advance(int32_t target_mcps, uint32_t dt_us, int32_t noise_mcps, bool stalled) {
    const int64_t diff = static_cast<int64_t>(target_mcps) - speed_mcps;
    speed_mcps += static_cast<int32_t>(diff * static_cast<int64_t>(dt_us) / kPlantTauUs) + noise_mcps;
    if (stalled) speed_mcps = 0;
    position_ucount += static_cast<int64_t>(speed_mcps) * static_cast<int64_t>(dt_us) / 1000;
  }
  int32_t count() const { return static_cast<int32_t>(position_ucount / 1000000); }
};

class InputGenerator {
 public:
  InputGenerator()
      : rng_{0x2545f491u},
        now_us_(kStartUs),
        left_{0, kStartCountLeft * int64_t{1000000}},
        right_{0, kStartCountRight * int64_t{1000000}} {}

  StepInput next(uint32_t step) {
    if (step % kStepsPerCommand == 0) new_command(step / kStepsPerCommand);
    const uint32_t dt_us = 4000u + rng_.below(2001);
    now_us_ += dt_us;
    // wheel surface speeds in mm/s -> counts/s, times 1000
    const int32_t turn_mm_s = angular_mrad_s_ * kHalfTrackMm / 1000;
    const int32_t left_mm_s = linear_mm_s_ - turn_mm_s, right_mm_s = linear_mm_s_ + turn_mm_s;
    const int64_t scale = static_cast<int64_t>(kCountsPerRev) * 1000 * 1000;
    const int32_t noise_left = rng_.range(-20000, 20000), noise_right = rng_.range(-20000, 20000);
    const bool stopped = linear_mm_s_ == 0 && angular_mrad_s_ == 0;  // no noise: let the wheels come to rest
    left_.advance(static_cast<int32_t>(left_mm_s * scale / kCircumferenceUm), dt_us, stopped ? 0 : noise_left,
                  stall_left_);
    right_.advance(static_cast<int32_t>(right_mm_s * scale / kCircumferenceUm), dt_us, stopped ? 0 : noise_right,
                   false);
    return StepInput{left_.count(), right_.count(), now_us_, dt_us, linear_mm_s_, angular_mrad_s_};
  }

  // The sample the controller starts from.
  StepInput initial() const { return StepInput{left_.count(), right_.count(), now_us_, 0, 0, 0}; }

 private:
  void new_command(uint32_t segment) {
    linear_mm_s_ = rng_.range(-700, 700);  // beyond the 25 rad/s wheel limit at the extremes
    angular_mrad_s_ = rng_.range(-6000, 6000);
    if (segment % 6 == 1) {  // creeping: about one count per period, or fewer
      linear_mm_s_ = rng_.range(-40, 40);
      angular_mrad_s_ = rng_.range(-100, 100);
    }
    if (segment % 5 == 2) linear_mm_s_ = angular_mrad_s_ = 0;  // stop
    if (segment % 7 == 3) linear_mm_s_ = 0;                     // turn on the spot
    stall_left_ = segment % 9 == 6;                             // wheel blocked
  }

  Lcg rng_;
  uint64_t now_us_;
  int32_t linear_mm_s_ = 0;
  int32_t angular_mrad_s_ = 0;
  bool stall_left_ = false;
  PlantWheel left_, right_;
};

// ------------------------------------------------------------- control step
enum Output {
  kSpeedLeft,
  kSpeedRight,
  kTargetLeft,
  kTargetRight,
  kSetpointLeft,
  kSetpointRight,
  kDutyLeft,
  kDutyRight,
  kPoseX,
  kPoseY,
  kPoseHeading,
  kOutputCount
};

const char* const kOutputNames[kOutputCount] = {
    "speed_left",    "speed_right", "target_left", "target_right", "setpoint_left", "setpoint_right",
    "duty_left",     "duty_right",  "pose_x",      "pose_y",       "pose_heading",
};

int32_t wrapping_diff(int32_t later, int32_t earlier) {
  return static_cast<int32_t>(static_cast<uint32_t>(later) - static_cast<uint32_t>(earlier));
}

class ControlLoop {
 public:
  void init(const StepInput& first) {
    est_left_.configure(static_cast<float>(kCountsPerRev));
    est_right_.configure(static_cast<float>(kCountsPerRev));
    est_left_.reset(first.count_left, first.now_us);
    est_right_.reset(first.count_right, first.now_us);
    pid_left_.configure(kGains);
    pid_right_.configure(kGains);
    pid_left_.reset(0.0f);
    pid_right_.reset(0.0f);
    odometry_.reset(fw::Pose2D{0.0f, 0.0f, 0.0f});
    rad_per_count_ = fw::kTwoPi / static_cast<float>(kCountsPerRev);
    last_left_ = first.count_left;
    last_right_ = first.count_right;
  }

  // One 200 Hz control period, as the firmware's loop runs it.
  __attribute__((noinline)) void step(const StepInput& in, float* out) {
    const float speed_left = est_left_.update(in.count_left, in.now_us);
    const float speed_right = est_right_.update(in.count_right, in.now_us);

    const fw::Twist command = {static_cast<float>(in.linear_mm_s) * 0.001f,
                               static_cast<float>(in.angular_mrad_s) * 0.001f};
    const fw::WheelSpeeds target = fw::twist_to_wheel_speeds(command, kGeometry, kMaxWheelSpeedRadS);

    const float dt_s = static_cast<float>(in.dt_us) * 1e-6f;
    const float duty_left = pid_left_.step(target.left_rad_s, speed_left, dt_s, kAccelLimitRadS2);
    const float duty_right = pid_right_.step(target.right_rad_s, speed_right, dt_s, kAccelLimitRadS2);

    // count differences modulo 2^32, as the firmware takes them
    odometry_.update(static_cast<float>(wrapping_diff(in.count_left, last_left_)) * rad_per_count_,
                     static_cast<float>(wrapping_diff(in.count_right, last_right_)) * rad_per_count_, kGeometry);
    last_left_ = in.count_left;
    last_right_ = in.count_right;

    const fw::Pose2D& pose = odometry_.pose();
    out[kSpeedLeft] = speed_left;
    out[kSpeedRight] = speed_right;
    out[kTargetLeft] = target.left_rad_s;
    out[kTargetRight] = target.right_rad_s;
    out[kSetpointLeft] = pid_left_.setpoint_rad_s();
    out[kSetpointRight] = pid_right_.setpoint_rad_s();
    out[kDutyLeft] = duty_left;
    out[kDutyRight] = duty_right;
    out[kPoseX] = pose.x_m;
    out[kPoseY] = pose.y_m;
    out[kPoseHeading] = pose.heading_rad;
  }

 private:
  fw::SpeedEstimator est_left_, est_right_;
  fw::WheelSpeedController pid_left_, pid_right_;
  fw::Odometry odometry_;
  float rad_per_count_ = 0.0f;
  int32_t last_left_ = 0, last_right_ = 0;
};

// -------------------------------------------------------------------- hashing
struct Fnv1a {
  uint32_t h = 2166136261u;
  void add_u32(uint32_t v) {
    for (int i = 0; i < 4; ++i) {
      h ^= v & 0xffu;
      h *= 16777619u;
      v >>= 8;
    }
  }
  void add_f32(float f) {
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    add_u32(u);
  }
};

uint32_t bits_of(float f) {
  uint32_t u;
  memcpy(&u, &f, sizeof u);
  return u;
}

void print_kv_hex(const char* key, uint32_t v) {
  out_str(key);
  out_str("=");
  out_hex(v);
  out_str("\n");
}

}  // namespace

int main() {
  // Calibration: CCOUNT ticks per instruction, and an empty measurement (the
  // markers' and the CCOUNT reads' own cost, subtracted from every step).
  const uint32_t calib_loops = 20000;
  const uint32_t calib_ticks = calibration_ticks(calib_loops);
  const uint32_t empty_t0 = cycle_count();
  replay_mark_begin();
  replay_mark_end();
  const uint32_t empty_ticks = cycle_count() - empty_t0;
  uint64_t step_ticks_sum = 0;
  uint32_t step_ticks_min = 0xffffffffu, step_ticks_max = 0;

  // Locals, not globals: start.S runs no global constructors.
  ControlLoop loop;
  InputGenerator inputs;
  loop.init(inputs.initial());
  Fnv1a input_hash, output_hash;
  float out[kOutputCount] = {};
  uint32_t nonfinite = 0;

  out_str("target=" REPLAY_TARGET "\n");
  for (uint32_t step = 0; step < REPLAY_STEPS; ++step) {
    const StepInput in = inputs.next(step);
    input_hash.add_u32(static_cast<uint32_t>(in.count_left));
    input_hash.add_u32(static_cast<uint32_t>(in.count_right));
    input_hash.add_u32(static_cast<uint32_t>(in.now_us));
    input_hash.add_u32(static_cast<uint32_t>(in.now_us >> 32));
    input_hash.add_u32(static_cast<uint32_t>(in.linear_mm_s));
    input_hash.add_u32(static_cast<uint32_t>(in.angular_mrad_s));

    const uint32_t t0 = cycle_count();
    replay_mark_begin();
    loop.step(in, out);
    replay_mark_end();
    const uint32_t ticks = cycle_count() - t0;
    step_ticks_sum += ticks;
    step_ticks_min = ticks < step_ticks_min ? ticks : step_ticks_min;
    step_ticks_max = ticks > step_ticks_max ? ticks : step_ticks_max;

    for (int i = 0; i < kOutputCount; ++i) {
      output_hash.add_f32(out[i]);
      if ((bits_of(out[i]) & 0x7f800000u) == 0x7f800000u) ++nonfinite;
    }
    if ((step + 1) % 256 == 0) {  // checkpoints, to locate a divergence
      out_str("checkpoint=");
      out_dec(step + 1);
      for (int i = 0; i < kOutputCount; ++i) {
        out_str(",");
        out_hex(bits_of(out[i]));
      }
      out_str("\n");
    }
  }

  out_str("steps=");
  out_dec(REPLAY_STEPS);
  out_str("\n");
  print_kv_hex("input_hash", input_hash.h);
  print_kv_hex("output_hash", output_hash.h);
  out_str("nonfinite=");
  out_dec(nonfinite);
  out_str("\n");
  for (int i = 0; i < kOutputCount; ++i) {
    out_str("final.");
    print_kv_hex(kOutputNames[i], bits_of(out[i]));
  }
  out_str("control_state_bytes=");  // RAM the controller's state needs (both wheels, odometry)
  out_dec(static_cast<uint32_t>(sizeof loop));
  out_str("\n");
  out_str("ccount.calib_instructions=");
  out_dec(2 * calib_loops + 1);
  out_str("\n");
  print_kv_hex("ccount.calib_ticks", calib_ticks);
  print_kv_hex("ccount.empty_ticks", empty_ticks);
  print_kv_hex("ccount.step_ticks_sum_hi", static_cast<uint32_t>(step_ticks_sum >> 32));
  print_kv_hex("ccount.step_ticks_sum_lo", static_cast<uint32_t>(step_ticks_sum));
  print_kv_hex("ccount.step_ticks_min", step_ticks_min);
  print_kv_hex("ccount.step_ticks_max", step_ticks_max);
  out_str("done=1\n");
  return 0;
}
