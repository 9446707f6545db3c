// A first-order model of an N20 100:1 gear motor behind an L293D, for the stand-alone SITL process
// (the sim bridge has its own physics): duty below the stiction threshold does not turn the wheel,
// above it the speed follows duty * no-load speed with the motor's time constant.
#pragma once

#include <math.h>
#include <stdint.h>

namespace floorloop {
namespace firmware {
namespace sitl {

struct MotorModel {
  float no_load_speed_rad_s = 31.4f;  // 300 rpm at the wheel
  float time_constant_s = 0.03f;
  float stiction_duty = 0.07f;
  float counts_per_rev = 2800.0f;

  double angle_rad = 0.0;
  float speed_rad_s = 0.0f;

  void step(float duty, float dt_s) {
    const float drive = fabsf(duty) < stiction_duty ? 0.0f : duty;
    speed_rad_s += (drive * no_load_speed_rad_s - speed_rad_s) * (dt_s / time_constant_s);
    angle_rad += static_cast<double>(speed_rad_s * dt_s);
  }

  int32_t encoder_count() const {
    return static_cast<int32_t>(floor(angle_rad / (2.0 * M_PI) * static_cast<double>(counts_per_rev)));
  }
};

}  // namespace sitl
}  // namespace firmware
}  // namespace floorloop
