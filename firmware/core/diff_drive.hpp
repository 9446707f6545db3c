// Differential-drive kinematics: body twist <-> wheel speeds, and the wheel speed limit.
#pragma once

#include "core/control_math.hpp"

namespace floorloop::firmware {

struct WheelSpeeds {
  float left_rad_s;
  float right_rad_s;
};

// Forward speed along the heading and counter-clockwise turn rate.
struct Twist {
  float linear_m_s;
  float angular_rad_s;
};

struct DriveGeometry {
  float wheel_radius_m;
  float wheelbase_m;  // between the wheel contact points
};

// Both wheels scaled by the same factor when either exceeds max_wheel_speed_rad_s, so the ratio
// of the wheel speeds, and with it the path's curvature, is kept. A limit below 0 counts as 0.
inline WheelSpeeds limit_wheel_speeds(WheelSpeeds speeds, float max_wheel_speed_rad_s) {
  const float limit_rad_s = max(max_wheel_speed_rad_s, 0.0f);
  const float fastest_rad_s = max(abs(speeds.left_rad_s), abs(speeds.right_rad_s));
  if (fastest_rad_s <= limit_rad_s) return speeds;
  const float scale = limit_rad_s / fastest_rad_s;
  // Clamped because fastest * (limit / fastest) can round one ulp past the limit.
  return WheelSpeeds{clamp(speeds.left_rad_s * scale, -limit_rad_s, limit_rad_s),
                     clamp(speeds.right_rad_s * scale, -limit_rad_s, limit_rad_s)};
}

inline WheelSpeeds twist_to_wheel_speeds(const Twist& twist, const DriveGeometry& geometry,
                                         float max_wheel_speed_rad_s) {
  const float turn_m_s = twist.angular_rad_s * geometry.wheelbase_m * 0.5f;
  const WheelSpeeds speeds{(twist.linear_m_s - turn_m_s) / geometry.wheel_radius_m,
                           (twist.linear_m_s + turn_m_s) / geometry.wheel_radius_m};
  return limit_wheel_speeds(speeds, max_wheel_speed_rad_s);
}

inline Twist wheel_speeds_to_twist(const WheelSpeeds& speeds, const DriveGeometry& geometry) {
  const float left_m_s = speeds.left_rad_s * geometry.wheel_radius_m;
  const float right_m_s = speeds.right_rad_s * geometry.wheel_radius_m;
  return Twist{(left_m_s + right_m_s) * 0.5f, (right_m_s - left_m_s) / geometry.wheelbase_m};
}

}  // namespace floorloop::firmware
