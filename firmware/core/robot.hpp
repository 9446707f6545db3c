// The robot: command handling of every protocol message, the two wheel speed loops, odometry,
// telemetry and the failsafe, on top of the HAL. A board calls boot() once, handle_packet() for
// every datagram it receives, and step() as often as it can.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "core/config.hpp"
#include "core/diff_drive.hpp"
#include "core/hal.hpp"
#include "core/odometry.hpp"
#include "core/speed_estimator.hpp"
#include "core/wheel_pid.hpp"
#include "floorloop/protocol/codec.hpp"

namespace floorloop {
namespace firmware {

// The link_id of the robot's own signed stream.
constexpr uint8_t kRobotLinkId = 0;
constexpr uint32_t kCapabilities =
    proto::capability::kWheelSpeeds | proto::capability::kTwist | proto::capability::kParams |
    proto::capability::kTelemetry | proto::capability::kPersistentConfig | proto::capability::kSerialConsole |
    proto::capability::kOdometry;

class Robot {
 public:
  explicit Robot(Hal& hal) : hal_(hal) {}

  // Loads the configuration (defaults when missing or corrupt), counts the boot and restores the
  // replay floor. Everything else starts from zero, as after a power cycle.
  void boot();
  void handle_packet(const uint8_t* data, size_t len, const PeerAddress& from);
  void step();

  // The configuration in use; the console edits it and save_config() persists it.
  Config& config() { return active_; }
  const Config& config() const { return active_; }
  bool save_config();
  // Applies edited parameters and key to the running loops.
  void apply_config();

  uint16_t fault_flags() const { return faults_; }
  // For faults only the board sees (e.g. proto::fault::kStaticIpRejected); shown in TELEMETRY.
  void set_board_fault(uint16_t flag, bool on) { set_fault(flag, on); }
  proto::RobotState state() const { return state_; }
  const Pose2D& pose() const { return odometry_.pose(); }
  WheelSpeeds measured() const { return {left_.speed.speed_rad_s(), right_.speed.speed_rad_s()}; }
  WheelSpeeds commanded() const { return {left_.pid.setpoint_rad_s(), right_.pid.setpoint_rad_s()}; }
  WheelSpeeds duty() const { return {left_.pid.duty(), right_.pid.duty()}; }
  // The freshness state, read-only: what the stateful fuzzer (firmware/test/fuzz) checks acceptance by.
  const proto::ReplayWindow& replay_window() const { return replay_; }

 private:
  struct Wheel {
    SpeedEstimator speed;
    WheelSpeedController pid;
    int32_t last_count = 0;
  };

  void run_control(uint64_t now_us, float dt_s);
  void start_ramps_at_measured_speed();
  float motion_target_update(uint64_t now_us);
  void update_battery(float dt_s);
  void dispatch(const proto::FrameView& view, const PeerAddress& from);
  void start_motion(const WheelSpeeds& target, float lifetime_s, const proto::FrameView& view,
                    const PeerAddress& from);
  void reply_nack(const proto::FrameView& view, proto::Error reason, const PeerAddress& to, uint64_t detail);
  void reply_ack(const proto::FrameView& view, const PeerAddress& to);
  void reply_param(uint16_t param_id, const PeerAddress& to);
  void send_telemetry(uint64_t now_us);
  bool persist(const Config& stored);
  bool keep_mark_ahead(uint64_t Config::*mark, uint64_t value);
  uint32_t uptime_ms() { return static_cast<uint32_t>((hal_.now_us() - boot_us_) / 1000); }

  template <class Message>
  void send(const Message& message, const PeerAddress& to, bool sign);

  float param(proto::ParamId id) const { return active_.param(id); }
  void set_fault(uint16_t flag, bool on) { faults_ = on ? (faults_ | flag) : (faults_ & ~flag); }

  Hal& hal_;
  Config active_ = {};
  Config stored_ = {};
  proto::FrameKey key_;
  proto::ReplayWindow replay_;
  uint64_t tx_counter_ = 0;
  uint16_t tx_seq_ = 0;

  Wheel left_;
  Wheel right_;
  Odometry odometry_;
  DriveGeometry geometry_ = {};

  proto::RobotState state_ = proto::RobotState::kIdle;
  uint16_t faults_ = 0;
  bool motion_active_ = false;
  bool estop_latched_ = false;
  bool stop_pending_ = false;  // motion ended and the wheels are not yet at rest: brake
  WheelSpeeds motion_target_ = {};
  uint64_t boot_us_ = 0;
  uint64_t last_control_us_ = 0;
  uint64_t last_telemetry_us_ = 0;
  uint64_t last_step_us_ = 0;
  uint64_t last_command_us_ = 0;  // last accepted motion command: what the failsafe counts
  bool heard_host_ = false;
  uint64_t motion_expiry_us_ = 0;
  float low_battery_s_ = 0.0f;  // how long the battery has been below its cut-off
  float nack_tokens_ = 0.0f;
  PeerAddress telemetry_peer_ = {};
};

}  // namespace firmware
}  // namespace floorloop
