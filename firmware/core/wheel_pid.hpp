// Speed loop of one wheel: the duty that drives the measured wheel speed to a ramped setpoint.
#pragma once

#include "core/control_math.hpp"

namespace floorloop::firmware {

// Duty is the signed PWM fraction in [-1, 1]. The defaults are in the parameter table
// (protocol/messages.toml); a controller that was never configured has all gains 0 and outputs 0.
struct PidGains {
  float kp;                   // duty per rad/s of speed error
  float ki;                   // duty per rad of accumulated speed error
  float kd;                   // duty per rad/s^2 of measured acceleration
  float feedforward;          // duty per rad/s of setpoint
  float derivative_filter_s;  // time constant of the low-pass on the derivative
  float deadband_duty;        // added in the direction of motion, to overcome stiction
  float output_limit_duty;    // |duty| never exceeds this
};

class WheelSpeedController {
 public:
  void configure(const PidGains& gains) { gains_ = gains; }

  // Integrator 0, setpoint ramp starts at the measured speed, derivative filter primed.
  void reset(float measured_rad_s) {
    setpoint_rad_s_ = measured_rad_s;
    previous_measured_rad_s_ = measured_rad_s;
    filtered_accel_rad_s2_ = 0.0f;
    integrator_duty_ = 0.0f;
    duty_ = 0.0f;
  }

  // One step of dt_s, the real elapsed time (the loop's period jitters). The setpoint moves
  // toward target_rad_s by at most accel_limit_rad_s2 * dt_s; a limit that is not positive means
  // no ramp (a wrong limit then stops at once rather than never). Returns the signed duty, within
  // [-output_limit_duty, output_limit_duty]; a step with dt_s <= 0 changes nothing.
  float step(float target_rad_s, float measured_rad_s, float dt_s, float accel_limit_rad_s2) {
    if (!(dt_s > 0.0f)) return duty_;
    const bool ramping = ramp_setpoint(target_rad_s, dt_s, accel_limit_rad_s2);
    filter_derivative(measured_rad_s, dt_s);

    // Stopped: no duty at all, so the motor does not hum, and no integral left for the next start.
    if (target_rad_s == 0.0f && setpoint_rad_s_ == 0.0f) {
      integrator_duty_ = 0.0f;
      duty_ = 0.0f;
      return duty_;
    }

    const float error_rad_s = setpoint_rad_s_ - measured_rad_s;
    const float deadband_duty = abs(setpoint_rad_s_) > kDeadbandThresholdRadS
                                    ? sign(setpoint_rad_s_) * gains_.deadband_duty
                                    : 0.0f;
    const float base_duty = gains_.feedforward * setpoint_rad_s_ + deadband_duty +
                            gains_.kp * error_rad_s - gains_.kd * filtered_accel_rad_s2_;

    // The integrator learns what feed-forward gets wrong, so it pauses while the ramp limits the
    // setpoint: the wheel then trails the ramp by about its time constant, an error that vanishes
    // when the ramp ends and, if integrated, would come back as overshoot.
    //
    // Anti-windup by two rules. Conditional integration: while the output is saturated in the
    // direction of the error the integrator does not grow. Back-calculation: it never holds more
    // than it takes to put the output at the limit, so once the error allows, the output leaves
    // the limit at once instead of first unwinding a stored surplus.
    const float limit = gains_.output_limit_duty;
    const float held_duty = base_duty + integrator_duty_;
    const bool pushing_up = held_duty >= limit && error_rad_s > 0.0f;
    const bool pushing_down = held_duty <= -limit && error_rad_s < 0.0f;
    if (!ramping && !pushing_up && !pushing_down) {
      integrator_duty_ += gains_.ki * error_rad_s * dt_s;
    }
    integrator_duty_ = clamp(integrator_duty_, -limit - base_duty, limit - base_duty);

    // Clamped again because base + (limit - base) can round one ulp past the limit.
    duty_ = clamp(base_duty + integrator_duty_, -limit, limit);
    return duty_;
  }

  float setpoint_rad_s() const { return setpoint_rad_s_; }
  float duty() const { return duty_; }

 private:
  // Below this a setpoint is a numerical leftover, not a command to move: the slowest speed the
  // encoder resolves (SpeedEstimator) is about 0.02 rad/s.
  static constexpr float kDeadbandThresholdRadS = 0.02f;

  // Returns whether the limit held the setpoint back this step.
  bool ramp_setpoint(float target_rad_s, float dt_s, float accel_limit_rad_s2) {
    const float max_change_rad_s = accel_limit_rad_s2 * dt_s;
    const float change_rad_s = target_rad_s - setpoint_rad_s_;
    // Assigned rather than added when within reach, so the setpoint lands on the target exactly.
    if (!(accel_limit_rad_s2 > 0.0f) || abs(change_rad_s) <= max_change_rad_s) {
      setpoint_rad_s_ = target_rad_s;
      return false;
    }
    setpoint_rad_s_ += sign(change_rad_s) * max_change_rad_s;
    return true;
  }

  // Derivative of the measurement, not of the error: a setpoint change does not kick the output.
  void filter_derivative(float measured_rad_s, float dt_s) {
    const float raw_accel_rad_s2 = (measured_rad_s - previous_measured_rad_s_) / dt_s;
    previous_measured_rad_s_ = measured_rad_s;
    // Discretised first-order low-pass; stable for any dt_s, a pass-through for a 0 constant.
    const float blend = dt_s / (gains_.derivative_filter_s + dt_s);
    filtered_accel_rad_s2_ += (raw_accel_rad_s2 - filtered_accel_rad_s2_) * blend;
  }

  PidGains gains_ = {};
  float setpoint_rad_s_ = 0.0f;
  float previous_measured_rad_s_ = 0.0f;
  float filtered_accel_rad_s2_ = 0.0f;
  float integrator_duty_ = 0.0f;
  float duty_ = 0.0f;
};

}  // namespace floorloop::firmware
