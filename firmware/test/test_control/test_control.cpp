// Host tests of the firmware control core: the math helpers, kinematics and odometry against
// closed forms, and the speed estimator and wheel speed loop on a simulated N20 gear motor.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <functional>
#include <limits>
#include <random>
#include <vector>

#include "core/control_math.hpp"
#include "core/diff_drive.hpp"
#include "core/odometry.hpp"
#include "core/speed_estimator.hpp"
#include "core/wheel_pid.hpp"
// clang (unlike gcc) flags the float-to-double arguments of the generated setters in here.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wdouble-promotion"
#include "floorloop/protocol/messages.hpp"
#pragma GCC diagnostic pop

namespace {

namespace fw = floorloop::firmware;
namespace fp = floorloop::protocol;

constexpr double kPi = 3.14159265358979323846;
constexpr float kCountsPerRev = 2800.0f;
constexpr double kRadPerCount = 2.0 * kPi / static_cast<double>(kCountsPerRev);

// The defaults come from the parameter table, the one place they are written down.
float param_default(fp::ParamId id) {
  return fp::find_param(static_cast<uint16_t>(id))->default_value;
}

fw::PidGains default_gains() {
  return fw::PidGains{param_default(fp::ParamId::kPidKp),
                      param_default(fp::ParamId::kPidKi),
                      param_default(fp::ParamId::kPidKd),
                      param_default(fp::ParamId::kPidFeedforward),
                      param_default(fp::ParamId::kPidDerivativeFilterS),
                      param_default(fp::ParamId::kMotorDeadbandDuty),
                      param_default(fp::ParamId::kPidOutputLimitDuty)};
}

float default_accel_limit_rad_s2() { return param_default(fp::ParamId::kMaxWheelAccelRadS2); }

fw::WheelSpeedController default_controller() {
  fw::WheelSpeedController controller;
  controller.configure(default_gains());
  return controller;
}

// Prints a measured figure on a line of its own, for the record.
template <typename... Args>
void report(const char* format, Args... args) {
  std::printf("[ figures  ] ");
  std::printf(format, args...);
  std::printf("\n");
}

// The cumulative count of an encoder at this wheel angle, wrapping like the int32 register.
int32_t encoder_count(double angle_rad, int64_t offset_counts) {
  const int64_t count = offset_counts + static_cast<int64_t>(std::floor(angle_rad / kRadPerCount));
  return static_cast<int32_t>(static_cast<uint32_t>(count));
}

// Control periods: the nominal 5 ms, or drawn from 3-7 ms like a loop that jitters.
std::function<uint32_t()> fixed_periods() {
  return [] { return 5000u; };
}
std::function<uint32_t()> jittered_periods(uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<uint32_t> period_us(3000, 7000);
  return [=]() mutable { return period_us(rng); };
}

// An N20 gear motor seen at the wheel: first order with a 30 ms time constant, 31 rad/s at duty 1
// with no load, and Coulomb friction worth 0.07 duty that also holds a stopped wheel (stiction).
class MotorModel {
 public:
  double speed_rad_s = 0.0;
  double angle_rad = 0.0;
  bool stalled = false;  // wheel held: speed forced to 0

  // Holds the duty for `seconds`, integrated in steps of at most 50 us.
  template <typename Record>
  void run(double duty, double seconds, double start_s, Record&& record) {
    const int steps = static_cast<int>(std::ceil(seconds / 50e-6));
    const double h = seconds / steps;
    for (int i = 1; i <= steps; ++i) {
      advance(duty, h);
      record(start_s + i * h, speed_rad_s);
    }
  }

 private:
  static constexpr double kTimeConstantS = 0.030;
  static constexpr double kNoLoadRadS = 31.0;
  static constexpr double kFrictionDuty = 0.07;
  // Speed per duty, such that duty 1 minus friction gives the no-load speed.
  static constexpr double kRadSPerDuty = kNoLoadRadS / (1.0 - kFrictionDuty);

  void advance(double duty, double h) {
    const double drive_rad_s = kRadSPerDuty * duty;
    const double friction_rad_s = kRadSPerDuty * kFrictionDuty;
    if (stalled || (speed_rad_s == 0.0 && std::abs(drive_rad_s) <= friction_rad_s)) {
      speed_rad_s = 0.0;
      return;
    }
    const double direction =
        speed_rad_s != 0.0 ? std::copysign(1.0, speed_rad_s) : std::copysign(1.0, drive_rad_s);
    double next =
        speed_rad_s + (drive_rad_s - direction * friction_rad_s - speed_rad_s) * h / kTimeConstantS;
    if (next * direction < 0.0) next = 0.0;  // friction stops the wheel; it does not reverse it
    angle_rad += 0.5 * (speed_rad_s + next) * h;
    speed_rad_s = next;
  }
};

struct Sample {
  double time_s;
  double speed_rad_s;
};

// The loop as the firmware runs it: each period, read the encoder, estimate the speed, step the
// controller with the elapsed time, and hold its duty while the motor runs to the next period.
template <typename Controller>
class ClosedLoop {
 public:
  ClosedLoop(Controller controller, std::function<uint32_t()> periods_us)
      : controller_(controller), periods_us_(std::move(periods_us)) {
    estimator_.configure(kCountsPerRev);
    estimator_.reset(count(), now_us_);
    controller_.reset(0.0f);
  }

  void run(double seconds, float target_rad_s) {
    const uint64_t end_us = now_us_ + static_cast<uint64_t>(seconds * 1e6);
    while (now_us_ < end_us) {
      const float measured_rad_s = estimator_.update(count(), now_us_);
      const float dt_s = static_cast<float>(now_us_ - previous_us_) * 1e-6f;
      duty = controller_.step(target_rad_s, measured_rad_s, dt_s, default_accel_limit_rad_s2());
      duties.push_back(duty);
      const uint32_t period_us = periods_us_();
      motor.run(static_cast<double>(duty), period_us * 1e-6, time_s(),
                [this](double t, double v) { trace.push_back({t, v}); });
      previous_us_ = now_us_;
      now_us_ += period_us;
    }
  }

  double time_s() const { return (now_us_ - kStartUs) * 1e-6; }

  MotorModel motor;
  std::vector<Sample> trace;  // true wheel speed at every model step
  std::vector<float> duties;  // every duty the controller returned
  float duty = 0.0f;

 private:
  static constexpr uint64_t kStartUs = 1000000;

  int32_t count() const { return encoder_count(motor.angle_rad, 0); }

  Controller controller_;
  fw::SpeedEstimator estimator_;
  std::function<uint32_t()> periods_us_;
  uint64_t now_us_ = kStartUs;
  uint64_t previous_us_ = kStartUs - 5000;
};

struct StepMetrics {
  double settling_time_s;  // from start_s to the last time outside the band
  double overshoot;        // peak above the target, as a fraction of it
};

StepMetrics measure_step(const std::vector<Sample>& trace, double start_s, double target_rad_s,
                         double band = 0.02) {
  StepMetrics metrics{0.0, 0.0};
  for (const Sample& sample : trace) {
    if (sample.time_s < start_s) continue;
    metrics.overshoot =
        std::max(metrics.overshoot, (sample.speed_rad_s - target_rad_s) / target_rad_s);
    if (std::abs(sample.speed_rad_s - target_rad_s) > band * target_rad_s) {
      metrics.settling_time_s = sample.time_s - start_s;
    }
  }
  return metrics;
}

// Static instances on the chip must be constant-initialised (no global constructors): these only
// compile if the default constructors are constexpr.
constexpr fw::SpeedEstimator kConstantEstimator{};
constexpr fw::WheelSpeedController kConstantController{};
constexpr fw::Odometry kConstantOdometry{};

TEST(ControlCore, StaticInstancesStartAtZero) {
  EXPECT_EQ(kConstantEstimator.speed_rad_s(), 0.0f);
  EXPECT_EQ(kConstantController.duty(), 0.0f);
  EXPECT_EQ(kConstantController.setpoint_rad_s(), 0.0f);
  EXPECT_EQ(kConstantOdometry.pose().x_m, 0.0f);
}

// ---------------------------------------------------------------------------------------------
// control_math

TEST(ControlMath, SinCosMatchesLibmOverTenRadians) {
  double worst = 0.0;
  for (int i = -100000; i <= 100000; ++i) {
    const float angle = static_cast<float>(i) * 1e-4f;
    float s = 0.0f;
    float c = 0.0f;
    fw::sin_cos(angle, &s, &c);
    worst =
        std::max({worst, std::abs(static_cast<double>(s) - std::sin(static_cast<double>(angle))),
                  std::abs(static_cast<double>(c) - std::cos(static_cast<double>(angle)))});
  }
  report("sin_cos max error over [-10, 10] rad: %.3g", worst);
  EXPECT_LT(worst, 2e-6);
}

TEST(ControlMath, SinCosRejectsWhatItCannotReduce) {
  float s = 0.0f;
  float c = 0.0f;
  for (const float angle :
       {std::numeric_limits<float>::infinity(), std::numeric_limits<float>::quiet_NaN(), 1e6f}) {
    fw::sin_cos(angle, &s, &c);
    EXPECT_TRUE(std::isnan(s) && std::isnan(c)) << angle;
  }
}

TEST(ControlMath, WrapAngleLandsInHalfOpenRangeOnTheSameDirection) {
  for (int i = -20000; i <= 20000; ++i) {
    const float angle = static_cast<float>(i) * 0.01f;
    const float wrapped = fw::wrap_angle_rad(angle);
    ASSERT_GT(wrapped, -fw::kPi) << angle;
    ASSERT_LE(wrapped, fw::kPi) << angle;
    const double turns = (static_cast<double>(angle) - static_cast<double>(wrapped)) / (2.0 * kPi);
    ASSERT_NEAR(turns, std::round(turns), 1e-7) << angle;
  }
}

TEST(ControlMath, WrapAngleKeepsInRangeAnglesAndEdges) {
  EXPECT_EQ(fw::wrap_angle_rad(0.5f), 0.5f);
  EXPECT_EQ(fw::wrap_angle_rad(fw::kPi), fw::kPi);
  EXPECT_NEAR(fw::wrap_angle_rad(-fw::kPi), fw::kPi, 1e-6f);
  EXPECT_NEAR(fw::wrap_angle_rad(3.0f * fw::kPi), fw::kPi, 1e-6f);
  EXPECT_NEAR(fw::wrap_angle_rad(-7.0f), -7.0f + 2.0f * fw::kPi, 1e-6f);
  EXPECT_TRUE(std::isnan(fw::wrap_angle_rad(std::numeric_limits<float>::infinity())));
  EXPECT_TRUE(std::isnan(fw::wrap_angle_rad(-1e6f)));
}

TEST(ControlMath, ScalarHelpers) {
  static_assert(fw::clamp(5.0f, -1.0f, 1.0f) == 1.0f && fw::clamp(-5.0f, -1.0f, 1.0f) == -1.0f);
  static_assert(fw::clamp(0.25f, -1.0f, 1.0f) == 0.25f);
  static_assert(fw::min(1.0f, 2.0f) == 1.0f && fw::max(1.0f, 2.0f) == 2.0f);
  static_assert(fw::sign(-3.0f) == -1.0f && fw::sign(0.0f) == 0.0f && fw::sign(2.0f) == 1.0f);
  static_assert(fw::abs(-2.5f) == 2.5f && fw::abs(2.5f) == 2.5f);
  EXPECT_FALSE(std::signbit(fw::abs(-0.0f)));
  EXPECT_EQ(fw::sign(std::numeric_limits<float>::quiet_NaN()), 0.0f);
}

// ---------------------------------------------------------------------------------------------
// kinematics

constexpr fw::DriveGeometry kGeometry{0.0215f, 0.11f};
constexpr double kWheelRadiusM = static_cast<double>(kGeometry.wheel_radius_m);
constexpr double kWheelbaseM = static_cast<double>(kGeometry.wheelbase_m);

TEST(Kinematics, TwistRoundTrip) {
  for (const fw::Twist twist :
       {fw::Twist{0.3f, 0.0f}, fw::Twist{-0.2f, 1.5f}, fw::Twist{0.1f, -4.0f}}) {
    const fw::Twist back =
        fw::wheel_speeds_to_twist(fw::twist_to_wheel_speeds(twist, kGeometry, 100.0f), kGeometry);
    EXPECT_NEAR(back.linear_m_s, twist.linear_m_s, 1e-6f);
    EXPECT_NEAR(back.angular_rad_s, twist.angular_rad_s, 1e-5f);
  }
}

TEST(Kinematics, WheelSpeedsRoundTrip) {
  const fw::WheelSpeeds speeds{4.0f, -7.5f};
  const fw::WheelSpeeds back =
      fw::twist_to_wheel_speeds(fw::wheel_speeds_to_twist(speeds, kGeometry), kGeometry, 100.0f);
  EXPECT_NEAR(back.left_rad_s, speeds.left_rad_s, 1e-5f);
  EXPECT_NEAR(back.right_rad_s, speeds.right_rad_s, 1e-5f);
}

TEST(Kinematics, PureRotationTurnsTheWheelsOppositely) {
  const fw::WheelSpeeds speeds = fw::twist_to_wheel_speeds({0.0f, 2.0f}, kGeometry, 100.0f);
  EXPECT_EQ(speeds.left_rad_s, -speeds.right_rad_s);
  EXPECT_NEAR(speeds.right_rad_s, 2.0f * 0.055f / 0.0215f, 1e-5f);
}

TEST(Kinematics, LimitingKeepsTheCurvature) {
  const fw::Twist twist{1.0f, 3.0f};  // 46.5 and 46.5 + 15.3 rad/s: over a 25 rad/s limit
  const fw::WheelSpeeds speeds = fw::twist_to_wheel_speeds(twist, kGeometry, 25.0f);
  EXPECT_EQ(std::max(std::abs(speeds.left_rad_s), std::abs(speeds.right_rad_s)), 25.0f);
  const fw::Twist limited = fw::wheel_speeds_to_twist(speeds, kGeometry);
  EXPECT_LT(limited.linear_m_s, twist.linear_m_s);
  EXPECT_NEAR(limited.angular_rad_s / limited.linear_m_s, twist.angular_rad_s / twist.linear_m_s,
              1e-5f);
}

TEST(Kinematics, LimitsAreRespected) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> speed(-80.0f, 80.0f);
  for (int i = 0; i < 10000; ++i) {
    const fw::WheelSpeeds asked{speed(rng), speed(rng)};
    const fw::WheelSpeeds limited = fw::limit_wheel_speeds(asked, 25.0f);
    ASSERT_LE(std::abs(limited.left_rad_s), 25.0f);
    ASSERT_LE(std::abs(limited.right_rad_s), 25.0f);
    if (std::abs(asked.left_rad_s) <= 25.0f && std::abs(asked.right_rad_s) <= 25.0f) {
      ASSERT_EQ(limited.left_rad_s, asked.left_rad_s);
      ASSERT_EQ(limited.right_rad_s, asked.right_rad_s);
    } else {
      ASSERT_NEAR(limited.left_rad_s * asked.right_rad_s, limited.right_rad_s * asked.left_rad_s,
                  1e-2f);
    }
  }
  const fw::WheelSpeeds stopped = fw::limit_wheel_speeds({3.0f, -1.0f}, -5.0f);
  EXPECT_EQ(stopped.left_rad_s, 0.0f);
  EXPECT_EQ(stopped.right_rad_s, 0.0f);
}

// ---------------------------------------------------------------------------------------------
// odometry

// Drives `steps` equal wheel increments and returns the final pose.
fw::Pose2D drive(fw::Odometry& odometry, int steps, float left_rad, float right_rad) {
  for (int i = 0; i < steps; ++i) odometry.update(left_rad, right_rad, kGeometry);
  return odometry.pose();
}

TEST(Odometry, StraightLine) {
  fw::Odometry odometry;
  odometry.reset({0.0f, 0.0f, 0.0f});
  const fw::Pose2D pose = drive(odometry, 200, 0.05f, 0.05f);
  EXPECT_NEAR(pose.x_m, 200 * 0.05f * kGeometry.wheel_radius_m, 1e-6f);
  EXPECT_EQ(pose.y_m, 0.0f);
  EXPECT_EQ(pose.heading_rad, 0.0f);
}

TEST(Odometry, CircleOfKnownRadiusReturnsToStart) {
  constexpr double kRadiusM = 0.5;
  constexpr int kSteps = 2000;  // 10 s at 200 Hz
  const float left =
      static_cast<float>(2.0 * kPi * (kRadiusM - 0.5 * kWheelbaseM) / kWheelRadiusM / kSteps);
  const float right =
      static_cast<float>(2.0 * kPi * (kRadiusM + 0.5 * kWheelbaseM) / kWheelRadiusM / kSteps);
  fw::Odometry odometry;
  odometry.reset({0.0f, 0.0f, 0.0f});
  // Counter-clockwise around (0, R): half way round is (0, 2R), heading pi.
  const fw::Pose2D half = drive(odometry, kSteps / 2, left, right);
  EXPECT_NEAR(half.x_m, 0.0f, 1e-4f);
  EXPECT_NEAR(half.y_m, 2.0 * kRadiusM, 1e-4);
  EXPECT_NEAR(std::abs(half.heading_rad), fw::kPi, 1e-4f);
  const fw::Pose2D end = drive(odometry, kSteps / 2, left, right);
  const double miss_m = std::hypot(static_cast<double>(end.x_m), static_cast<double>(end.y_m));
  report("odometry: 0.5 m circle in %d steps misses the start by %.3g m", kSteps, miss_m);
  EXPECT_LT(miss_m, 1e-4);
  EXPECT_NEAR(end.heading_rad, 0.0f, 1e-4f);
}

TEST(Odometry, PureRotationTurnsFullCircleInPlace) {
  const float wheel_rad = static_cast<float>(kPi * kWheelbaseM / kWheelRadiusM / 400);
  fw::Odometry odometry;
  odometry.reset({0.1f, -0.2f, 0.0f});
  EXPECT_NEAR(drive(odometry, 100, -wheel_rad, wheel_rad).heading_rad, 0.5f * fw::kPi, 1e-5f);
  EXPECT_NEAR(std::abs(drive(odometry, 100, -wheel_rad, wheel_rad).heading_rad), fw::kPi, 1e-5f);
  EXPECT_NEAR(drive(odometry, 100, -wheel_rad, wheel_rad).heading_rad, -0.5f * fw::kPi, 1e-5f);
  const fw::Pose2D end = drive(odometry, 100, -wheel_rad, wheel_rad);
  EXPECT_NEAR(end.heading_rad, 0.0f, 1e-5f);
  EXPECT_EQ(end.x_m, 0.1f);
  EXPECT_EQ(end.y_m, -0.2f);
}

TEST(Odometry, ResetWrapsTheHeading) {
  fw::Odometry odometry;
  odometry.reset({1.0f, 2.0f, 7.0f});
  EXPECT_NEAR(odometry.pose().heading_rad, 7.0f - 2.0f * fw::kPi, 1e-6f);
}

// ---------------------------------------------------------------------------------------------
// SpeedEstimator

// Worst relative error of the estimate for a wheel turning at a constant speed, once settled.
double estimator_error(double speed_rad_s, std::function<uint32_t()> periods_us, uint32_t seed,
                       int64_t count_offset = 0, uint64_t start_us = 123456789) {
  std::mt19937 rng(seed);
  const double start_rad = std::uniform_real_distribution<double>(0.0, kRadPerCount)(rng);
  fw::SpeedEstimator estimator;
  estimator.configure(kCountsPerRev);
  uint64_t now_us = start_us;
  estimator.reset(encoder_count(start_rad, count_offset), now_us);
  double worst = 0.0;
  for (uint64_t elapsed_us = 0; elapsed_us < 2000000;) {
    const uint32_t period_us = periods_us();
    elapsed_us += period_us;
    now_us += period_us;
    const double angle_rad = start_rad + speed_rad_s * elapsed_us * 1e-6;
    const float estimate = estimator.update(encoder_count(angle_rad, count_offset), now_us);
    if (elapsed_us > 300000) {
      const double error = std::abs(static_cast<double>(estimate) - speed_rad_s);
      worst = std::max(worst, error / std::abs(speed_rad_s));
    }
  }
  return worst;
}

TEST(SpeedEstimator, ConstantSpeedsFromCrawlToFull) {
  // Below 0.5 rad/s the window is capped at 150 ms, and the sampling delay of its ends (one
  // period at most) sets the error; above, it spans 32 counts and count quantisation does.
  for (const double speed : {0.2, 0.3, 0.5, 1.0, 2.0, 5.0, 10.0, 15.0, 20.0, 30.0, -0.5, -12.0}) {
    double worst = 0.0;
    for (uint32_t seed = 1; seed <= 4; ++seed) {
      worst = std::max({worst, estimator_error(speed, fixed_periods(), seed),
                        estimator_error(speed, jittered_periods(seed), seed)});
    }
    report("estimator at %5.1f rad/s: worst error %.2f %%", speed, 100.0 * worst);
    EXPECT_LT(worst, std::abs(speed) < 0.5 ? 0.05 : 0.035) << speed;
  }
}

TEST(SpeedEstimator, HandlesCountWrap) {
  // Starts 10 counts short of the int32 limit, then runs through it, up and down.
  const int64_t near_max = std::numeric_limits<int32_t>::max() - 10;
  const int64_t near_min = std::numeric_limits<int32_t>::min() + 10;
  EXPECT_LT(estimator_error(20.0, fixed_periods(), 1, near_max), 0.035);
  EXPECT_LT(estimator_error(-20.0, fixed_periods(), 1, near_min), 0.035);
  EXPECT_LT(estimator_error(0.3, fixed_periods(), 1, near_max), 0.05);
}

TEST(SpeedEstimator, HandlesTheClockPassing32Bits) {
  // The estimator keeps the low 32 bits of now_us; this clock passes 2^32 us after 1 s.
  const uint64_t start_us = (uint64_t{1} << 32) - 1000000;
  EXPECT_LT(estimator_error(20.0, jittered_periods(1), 1, 0, start_us), 0.035);
  EXPECT_LT(estimator_error(0.3, jittered_periods(1), 1, 0, start_us), 0.05);
}

// Runs the wheel at speed_rad_s for 1 s, stops it dead, and returns the readings after the stop.
std::vector<Sample> readings_after_stop(double speed_rad_s) {
  fw::SpeedEstimator estimator;
  estimator.configure(kCountsPerRev);
  estimator.reset(0, 0);
  std::vector<Sample> after;
  for (uint64_t now_us = 5000; now_us <= 1500000; now_us += 5000) {
    const double moving_s = std::min(now_us, uint64_t{1000000}) * 1e-6;
    const float estimate = estimator.update(encoder_count(speed_rad_s * moving_s, 0), now_us);
    if (now_us > 1000000) after.push_back({now_us * 1e-6 - 1.0, static_cast<double>(estimate)});
  }
  return after;
}

TEST(SpeedEstimator, StoppedWheelReadsZeroInBoundedTime) {
  for (const double speed : {30.0, 2.0, 0.2}) {
    double below_tenth_s = -1.0;
    double zero_s = -1.0;
    for (const Sample& reading : readings_after_stop(speed)) {
      if (below_tenth_s < 0 && std::abs(reading.speed_rad_s) < 0.1) below_tenth_s = reading.time_s;
      if (zero_s < 0 && reading.speed_rad_s == 0.0) zero_s = reading.time_s;
      if (zero_s >= 0) {
        ASSERT_EQ(reading.speed_rad_s, 0.0) << "at " << reading.time_s << " s";
      }
    }
    report("estimator, stopped from %4.1f rad/s: < 0.1 rad/s in %.0f ms, 0 in %.0f ms", speed,
           1e3 * below_tenth_s, 1e3 * zero_s);
    EXPECT_GE(below_tenth_s, 0.0);
    EXPECT_LE(below_tenth_s, 0.035);
    EXPECT_GT(zero_s, 0.0);
    EXPECT_LE(zero_s, 0.125);
  }
}

TEST(SpeedEstimator, DitheringEncoderAtStandstillReadsNearZero) {
  fw::SpeedEstimator estimator;
  estimator.configure(kCountsPerRev);
  estimator.reset(100, 0);
  for (uint64_t now_us = 5000; now_us <= 2000000; now_us += 5000) {
    const int32_t count = 100 + static_cast<int32_t>((now_us / 20000) % 2);  // toggles every 20 ms
    const float estimate = estimator.update(count, now_us);
    if (now_us > 200000) {
      ASSERT_LT(std::abs(estimate), 0.05f) << now_us;
    }
  }
}

TEST(SpeedEstimator, IgnoresASampleWithoutElapsedTimeAndStartsAtZero) {
  fw::SpeedEstimator estimator;
  estimator.configure(kCountsPerRev);
  EXPECT_EQ(estimator.update(500, 1000), 0.0f);  // before reset: taken as the reset
  const float moving = estimator.update(520, 6000);
  EXPECT_NEAR(moving, 20 * kRadPerCount / 0.005, 1e-3);
  EXPECT_EQ(estimator.update(540, 6000), moving);
  EXPECT_EQ(estimator.speed_rad_s(), moving);
}

// ---------------------------------------------------------------------------------------------
// WheelSpeedController on the motor model

TEST(WheelSpeedController, StepSettlesInHalfASecond) {
  ClosedLoop<fw::WheelSpeedController> loop(default_controller(), fixed_periods());
  loop.run(2.0, 15.0f);
  const StepMetrics step = measure_step(loop.trace, 0.0, 15.0);
  report("step to 15 rad/s, 5 ms periods: settles (2 %%) in %.3f s, overshoot %.2f %%",
         step.settling_time_s, 100.0 * step.overshoot);
  EXPECT_LT(step.settling_time_s, 0.5);
  EXPECT_LT(step.overshoot, 0.05);
}

TEST(WheelSpeedController, JitteredPeriodsSettleTheSame) {
  ClosedLoop<fw::WheelSpeedController> loop(default_controller(), jittered_periods(42));
  loop.run(2.0, 15.0f);
  const StepMetrics step = measure_step(loop.trace, 0.0, 15.0);
  report("step to 15 rad/s, 3-7 ms periods: settles (2 %%) in %.3f s, overshoot %.2f %%",
         step.settling_time_s, 100.0 * step.overshoot);
  EXPECT_LT(step.settling_time_s, 0.5);
  EXPECT_LT(step.overshoot, 0.05);
}

TEST(WheelSpeedController, DutyStaysWithinTheOutputLimit) {
  fw::PidGains gains = default_gains();
  gains.output_limit_duty = 0.6f;
  fw::WheelSpeedController controller;
  controller.configure(gains);
  ClosedLoop<fw::WheelSpeedController> loop(controller, jittered_periods(3));
  loop.run(1.0, 30.0f);
  loop.run(1.5, -30.0f);
  for (const float duty : loop.duties) ASSERT_LE(std::abs(duty), 0.6f);
  EXPECT_EQ(*std::min_element(loop.duties.begin(), loop.duties.end()), -0.6f);
}

// The same control law with a plain integrator, to show what the anti-windup saves.
class PlainPiController {
 public:
  void reset(float measured_rad_s) { setpoint_rad_s_ = measured_rad_s; }
  float step(float target_rad_s, float measured_rad_s, float dt_s, float accel_limit_rad_s2) {
    const float max_change = accel_limit_rad_s2 * dt_s;
    setpoint_rad_s_ += std::clamp(target_rad_s - setpoint_rad_s_, -max_change, max_change);
    const float error = setpoint_rad_s_ - measured_rad_s;
    integral_duty_ += gains_.ki * error * dt_s;
    const float duty = gains_.feedforward * setpoint_rad_s_ +
                       std::copysign(gains_.deadband_duty, setpoint_rad_s_) + gains_.kp * error +
                       integral_duty_;
    return std::clamp(duty, -gains_.output_limit_duty, gains_.output_limit_duty);
  }

 private:
  fw::PidGains gains_ = default_gains();
  float setpoint_rad_s_ = 0.0f;
  float integral_duty_ = 0.0f;
};

// Holds the wheel for 1 s against a 20 rad/s target, then lets go.
template <typename Controller>
StepMetrics release_after_stall(Controller controller) {
  ClosedLoop<Controller> loop(controller, fixed_periods());
  loop.motor.stalled = true;
  loop.run(1.0, 20.0f);
  const double release_s = loop.time_s();
  loop.motor.stalled = false;
  loop.run(2.0, 20.0f);
  return measure_step(loop.trace, release_s, 20.0);
}

TEST(WheelSpeedController, AntiWindupAfterStall) {
  const StepMetrics ours = release_after_stall(default_controller());
  const StepMetrics plain = release_after_stall(PlainPiController());
  report(
      "released after 1 s stalled at 20 rad/s: overshoot %.2f %%, settles in %.3f s "
      "(plain PI: %.1f %%, %.3f s)",
      100.0 * ours.overshoot, ours.settling_time_s, 100.0 * plain.overshoot, plain.settling_time_s);
  EXPECT_LT(ours.overshoot, 0.05);
  EXPECT_LT(ours.settling_time_s, 0.5);
  EXPECT_GT(plain.overshoot, 4.0 * ours.overshoot);
}

TEST(WheelSpeedController, LeavesSaturationAsSoonAsTheErrorAllows) {
  fw::WheelSpeedController controller = default_controller();
  controller.reset(0.0f);
  // Stalled for 2 s against 20 rad/s: feed-forward, deadband and P alone ask for 1.12.
  for (int i = 0; i < 400; ++i) ASSERT_EQ(controller.step(20.0f, 0.0f, 0.005f, 0.0f), 1.0f);
  // With the error gone the output is feed-forward and deadband (0.72) less what the integrator
  // gave back while saturated (0.12), not a surplus of 0.3 * 20 * 2 = 12 to unwind.
  EXPECT_NEAR(controller.step(20.0f, 20.0f, 0.005f, 0.0f), 0.6f, 1e-5f);
}

TEST(WheelSpeedController, DeadbandMovesASlowCommand) {
  ClosedLoop<fw::WheelSpeedController> loop(default_controller(), fixed_periods());
  loop.run(2.0, 0.5f);
  const double moved_rad = loop.motor.angle_rad;
  double late_mean = 0.0;
  int late = 0;
  for (const Sample& sample : loop.trace) {
    if (sample.time_s > 1.0) {
      late_mean += sample.speed_rad_s;
      ++late;
    }
  }
  late_mean /= late;
  report("0.5 rad/s command: mean speed over the last second %.3f rad/s", late_mean);
  EXPECT_GT(moved_rad, 0.5);
  EXPECT_NEAR(late_mean, 0.5, 0.05);
}

TEST(WheelSpeedController, ZeroCommandGivesExactlyZeroDuty) {
  ClosedLoop<fw::WheelSpeedController> loop(default_controller(), jittered_periods(5));
  loop.run(0.5, 0.0f);
  for (const float duty : loop.duties) ASSERT_EQ(duty, 0.0f);
  loop.run(0.5, 10.0f);
  EXPECT_GT(loop.duty, 0.0f);
  loop.run(1.0, 0.0f);  // ramps down within 10 / 60 s, then must be silent
  EXPECT_EQ(loop.duty, 0.0f);
  EXPECT_EQ(loop.duties.back(), 0.0f);
}

TEST(WheelSpeedController, SetpointRampsAtTheAccelerationLimit) {
  fw::WheelSpeedController controller = default_controller();
  controller.reset(2.0f);
  EXPECT_EQ(controller.setpoint_rad_s(), 2.0f);
  controller.step(10.0f, 2.0f, 0.005f, 60.0f);
  EXPECT_NEAR(controller.setpoint_rad_s(), 2.3f, 1e-6f);
  controller.step(10.0f, 2.0f, 0.1f, 60.0f);
  EXPECT_NEAR(controller.setpoint_rad_s(), 8.3f, 1e-5f);
  controller.step(10.0f, 2.0f, 0.1f, 60.0f);
  EXPECT_EQ(controller.setpoint_rad_s(), 10.0f);
  controller.step(-1.0f, 2.0f, 0.005f, 0.0f);  // no ramp: straight to the target
  EXPECT_EQ(controller.setpoint_rad_s(), -1.0f);
  const float duty = controller.duty();
  EXPECT_EQ(controller.step(5.0f, 0.0f, 0.0f, 60.0f), duty);  // no time: nothing changes
  EXPECT_EQ(controller.setpoint_rad_s(), -1.0f);
}

TEST(WheelSpeedController, DerivativeActsOnTheMeasurementOnly) {
  fw::PidGains gains{0.0f, 0.0f, 0.01f, 0.0f, 0.0f, 0.0f, 1.0f};
  fw::WheelSpeedController controller;
  controller.configure(gains);
  controller.reset(0.0f);
  EXPECT_EQ(controller.step(10.0f, 0.0f, 0.01f, 0.0f), 0.0f);            // setpoint jump: no kick
  EXPECT_NEAR(controller.step(10.0f, 1.0f, 0.01f, 0.0f), -1.0f, 1e-6f);  // 100 rad/s^2 * 0.01
}

}  // namespace
