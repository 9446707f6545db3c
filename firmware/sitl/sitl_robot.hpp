// One emulated robot: the firmware core (Robot, Console) on the SITL HAL. Used by the C ABI
// (lockstep, driven by the sim bridge) and by the real-time process.
#pragma once

#include <memory>

#include "core/console.hpp"
#include "core/robot.hpp"
#include "sitl/sitl_hal.hpp"

namespace floorloop {
namespace firmware {
namespace sitl {

class SitlRobot {
 public:
  // Powered off: load storage into hal() if there is any, then boot().
  SitlRobot() : robot_(std::make_unique<Robot>(hal_)), console_(std::make_unique<Console>(*robot_, hal_)) {}

  // Power on (again): the firmware starts afresh; only the HAL's storage survives.
  void boot() {
    robot_ = std::make_unique<Robot>(hal_);
    console_ = std::make_unique<Console>(*robot_, hal_);
    robot_->boot();
  }

  SitlHal& hal() { return hal_; }
  Robot& robot() { return *robot_; }
  Console& console() { return *console_; }

 private:
  SitlHal hal_;
  std::unique_ptr<Robot> robot_;
  std::unique_ptr<Console> console_;
};

}  // namespace sitl
}  // namespace firmware
}  // namespace floorloop
