// Dead reckoning from the wheel rotations of each control period.
#pragma once

#include "core/control_math.hpp"
#include "core/diff_drive.hpp"

namespace floorloop::firmware {

// Counter-clockwise heading from the x axis, in (-pi, pi].
struct Pose2D {
  float x_m;
  float y_m;
  float heading_rad;
};

// Exact arc integration: within one update the wheels are taken to turn at constant speeds, so
// the robot moves on a circular arc, whose chord is followed exactly (no error for a constant
// twist however long the step, unlike Euler or midpoint integration).
class Odometry {
 public:
  void reset(const Pose2D& pose) {
    pose_ = pose;
    pose_.heading_rad = wrap_angle_rad(pose.heading_rad);
  }

  void update(float left_wheel_delta_rad, float right_wheel_delta_rad,
              const DriveGeometry& geometry) {
    const float left_m = left_wheel_delta_rad * geometry.wheel_radius_m;
    const float right_m = right_wheel_delta_rad * geometry.wheel_radius_m;
    const float arc_m = (left_m + right_m) * 0.5f;
    const float turn_rad = (right_m - left_m) / geometry.wheelbase_m;
    // The chord of an arc of length s turning by t has length s * sin(t/2) / (t/2) and points
    // along the heading halfway through the turn.
    const float half_turn_rad = turn_rad * 0.5f;
    const float chord_m = arc_m * sin_over_x(half_turn_rad);
    float sin_heading = 0.0f;
    float cos_heading = 0.0f;
    sin_cos(pose_.heading_rad + half_turn_rad, &sin_heading, &cos_heading);
    pose_.x_m += chord_m * cos_heading;
    pose_.y_m += chord_m * sin_heading;
    pose_.heading_rad = wrap_angle_rad(pose_.heading_rad + turn_rad);
  }

  const Pose2D& pose() const { return pose_; }

 private:
  // sin(x)/x; its Taylor series near 0, where the quotient would lose precision or divide by 0
  // (the first omitted term, x^6/5040, is below 1e-9 there).
  static float sin_over_x(float x) {
    if (abs(x) < 0.1f) {
      const float z = x * x;
      return 1.0f + z * (-1.0f / 6.0f + z * (1.0f / 120.0f));
    }
    float sin_x = 0.0f;
    float cos_x = 0.0f;
    sin_cos(x, &sin_x, &cos_x);
    return sin_x / x;
  }

  Pose2D pose_ = {0.0f, 0.0f, 0.0f};
};

}  // namespace floorloop::firmware
