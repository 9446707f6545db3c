#include "core/robot.hpp"

#include "core/control_math.hpp"

namespace floorloop {
namespace firmware {

namespace {

using proto::Error;
using proto::ParamId;

constexpr float kNacksPerSecond = 20.0f;
constexpr float kLowBatteryHoldS = 0.5f;      // below cut-off this long before motion is cut
constexpr float kLowBatteryHysteresisV = 0.2f;
constexpr uint64_t kUsPerS = 1000000;
// Below this measured speed a wheel counts as at rest and the brake is released: about what the
// speed estimator still resolves within one control period, well under a millimetre per second
// of drift at the wheel.
constexpr float kAtRestRadS = 0.1f;
constexpr float kMaxCommandAgeS = 65.535f;  // TELEMETRY.last_command_age_s saturates here

uint64_t seconds_to_us(float s) { return static_cast<uint64_t>(s * 1e6f); }

// Errors of SPEC.md 5 steps 10-13: the header and CRC were intact, so the sender can be answered.
bool answerable(Error e) {
  return e == Error::kAuthRequired || e == Error::kNoKey || e == Error::kBadTag || e == Error::kReplayed ||
         e == Error::kLinkTableFull || e == Error::kOutOfRange;
}

}  // namespace

void Robot::boot() {
  uint8_t blob[kConfigBlobSize];
  const size_t len = hal_.storage_read(blob, sizeof blob);
  Config loaded = default_config();
  const ConfigStatus status = deserialize_config(blob, len, &loaded);
  set_fault(proto::fault::kConfigDefaults, status != ConfigStatus::kLoaded);  // until a save_config()
  if (status == ConfigStatus::kCorrupt) hal_.log("config: stored blob corrupt, using defaults");
  if (status == ConfigStatus::kOtherVersion) hal_.log("config: stored blob of another version, using defaults");
  loaded.boot_count += 1;
  active_ = loaded;
  stored_ = loaded;
  // A corrupt blob cannot say which timestamps were accepted; the marks read as 0 then, which is
  // why the host's timestamps (10 us since 2025) are far above anything a robot reserves.
  replay_ = proto::ReplayWindow(loaded.rx_replay_mark);
  tx_counter_ = loaded.tx_counter_mark;
  persist(stored_);  // the boot count, before anything else happens
  apply_config();
  boot_us_ = hal_.now_us();
  last_command_us_ = boot_us_;  // the age telemetry reports before any motion command
  last_control_us_ = boot_us_;
  last_telemetry_us_ = boot_us_;
  last_step_us_ = boot_us_;
  nack_tokens_ = kNacksPerSecond;
  int32_t left = 0, right = 0;
  hal_.read_encoders(&left, &right);
  left_.last_count = left;
  right_.last_count = right;
  left_.speed.reset(left, boot_us_);
  right_.speed.reset(right, boot_us_);
  left_.pid.reset(0.0f);
  right_.pid.reset(0.0f);
  odometry_.reset(Pose2D{0.0f, 0.0f, 0.0f});
  hal_.set_motor_duty(0.0f, 0.0f);
}

void Robot::apply_config() {
  if (active_.has_key) key_.init(active_.key);
  set_fault(proto::fault::kNoKey, !active_.has_key);
  const PidGains gains{param(ParamId::kPidKp), param(ParamId::kPidKi), param(ParamId::kPidKd),
                       param(ParamId::kPidFeedforward), param(ParamId::kPidDerivativeFilterS),
                       param(ParamId::kMotorDeadbandDuty), param(ParamId::kPidOutputLimitDuty)};
  left_.pid.configure(gains);
  right_.pid.configure(gains);
  left_.speed.configure(param(ParamId::kEncoderCountsPerRev));
  right_.speed.configure(param(ParamId::kEncoderCountsPerRev));
  geometry_ = DriveGeometry{param(ParamId::kWheelRadiusM), param(ParamId::kWheelbaseM)};
}

bool Robot::save_config() {
  stored_ = active_;
  const bool ok = persist(stored_);
  // The configuration in use is now the stored one, not the defaults of a missing blob.
  if (ok) set_fault(proto::fault::kConfigDefaults, false);
  apply_config();
  return ok;
}

bool Robot::persist(const Config& stored) {
  uint8_t blob[kConfigBlobSize];
  const bool ok = hal_.storage_write(blob, serialize_config(stored, blob, sizeof blob));
  set_fault(proto::fault::kStorageError, !ok);
  return ok;
}

// SPEC.md 4: before acting on a timestamp above a stored mark (the received floor, or the robot's
// own transmit counter), move the mark a reserve ahead. The new mark counts only once it is in
// flash: after a failed write nothing above the old one is used, so nothing accepted or sent now
// can be replayed after a reboot.
bool Robot::keep_mark_ahead(uint64_t Config::*mark, uint64_t value) {
  if (value <= stored_.*mark) return true;
  Config next = stored_;
  next.*mark = value + proto::kReplayReserve;
  if (!persist(next)) return false;
  stored_.*mark = active_.*mark = next.*mark;
  return true;
}

// ------------------------------------------------------------------------------------ receiving

void Robot::handle_packet(const uint8_t* data, size_t len, const PeerAddress& from) {
  // Frames addressed to other robots are dropped before decoding: they must not touch the
  // freshness state (a corrupted robot_id byte is then just a lost frame).
  if (len > 7 && data[7] != active_.robot_id && data[7] != proto::kBroadcastRobotId) return;
  proto::FrameView view;
  const Error error = proto::decode_frame(data, len, active_.has_key ? &key_ : nullptr, &replay_, &view);
  // Frames for other robots are dropped silently; broadcast is for DISCOVER only.
  const bool for_us = view.robot_id == active_.robot_id ||
                      (view.robot_id == proto::kBroadcastRobotId && view.msg_id == proto::Discover::kId);
  if (error != Error::kOk) {
    if (answerable(error) && for_us) {
      // REPLAYED: what the stream's next timestamp must exceed (SPEC.md 4), not other streams' state.
      reply_nack(view, error, from, error == Error::kReplayed ? replay_.bound(view.link_id) : 0);
    }
    return;
  }
  if (!for_us) return;
  if (view.is_signed) {
    if (!keep_mark_ahead(&Config::rx_replay_mark, view.timestamp)) {
      reply_nack(view, Error::kStorageFailed, from, 0);
      return;
    }
    // Any authenticated frame keeps the link (telemetry's peer); only motion commands hold off the
    // failsafe, so a host whose control loop hung while its heartbeat runs does not keep driving.
    heard_host_ = true;
    telemetry_peer_ = from;
  }
  dispatch(view, from);
}

void Robot::dispatch(const proto::FrameView& view, const PeerAddress& from) {
  switch (view.msg_id) {
    case proto::Discover::kId: {
      proto::Discover discover;
      proto::read_message(view, &discover);
      proto::Identity identity;
      identity.nonce = discover.nonce;
      identity.robot_id = active_.robot_id;
      const FirmwareVersion version = hal_.firmware_version();
      identity.firmware_major = version.major;
      identity.firmware_minor = version.minor;
      identity.firmware_patch = version.patch;
      identity.protocol_version = proto::kProtocolVersion;
      identity.capabilities = kCapabilities | (active_.has_key ? 0u : proto::capability::kUnprovisioned);
      identity.boot_count = active_.boot_count;
      identity.uptime_s_raw = uptime_ms();
      // Signed only when asked signed: an unsigned broadcast must not spend the transmit counter.
      send(identity, from, view.is_signed);
      return;
    }
    case proto::Ping::kId: {
      proto::Ping ping;
      proto::read_message(view, &ping);
      proto::Pong pong;
      pong.nonce = ping.nonce;
      pong.sent_time_s_raw = ping.sent_time_s_raw;
      pong.uptime_s_raw = uptime_ms();
      send(pong, from, view.is_signed);
      return;
    }
    case proto::SetWheelSpeeds::kId: {
      proto::SetWheelSpeeds wheels;
      proto::read_message(view, &wheels);
      const WheelSpeeds target = limit_wheel_speeds(WheelSpeeds{wheels.left_rad_s(), wheels.right_rad_s()},
                                                    param(ParamId::kMaxWheelSpeedRadS));
      start_motion(target, wheels.lifetime_s(), view, from);
      return;
    }
    case proto::SetTwist::kId: {
      proto::SetTwist twist;
      proto::read_message(view, &twist);
      const WheelSpeeds target = twist_to_wheel_speeds(Twist{twist.linear_m_s(), twist.angular_rad_s()},
                                                       geometry_, param(ParamId::kMaxWheelSpeedRadS));
      start_motion(target, twist.lifetime_s(), view, from);
      return;
    }
    case proto::Stop::kId:
      motion_active_ = false;
      reply_ack(view, from);
      return;
    case proto::Estop::kId:
      estop_latched_ = true;
      motion_active_ = false;
      hal_.brake_motors();  // now, not at the next control step
      start_ramps_at_measured_speed();
      reply_ack(view, from);
      return;
    case proto::ClearEstop::kId:
      estop_latched_ = false;
      reply_ack(view, from);
      return;
    case proto::GetParam::kId: {
      proto::GetParam get;
      proto::read_message(view, &get);
      if (proto::find_param(get.param_id) == nullptr) {
        reply_nack(view, Error::kUnknownParam, from, 0);
        return;
      }
      reply_param(get.param_id, from);
      return;
    }
    case proto::SetParam::kId: {
      proto::SetParam set;
      proto::read_message(view, &set);
      const Error error = active_.set_param(set.param_id, set.value);
      if (error != Error::kOk) {
        reply_nack(view, error, from, 0);
        return;
      }
      apply_config();
      if (set.persist != 0 && !save_config()) {
        reply_nack(view, Error::kStorageFailed, from, 0);
        return;
      }
      reply_param(set.param_id, from);
      return;
    }
    default:
      reply_nack(view, Error::kWrongDirection, from, 0);  // a robot-to-host message sent to a robot
  }
}

void Robot::start_motion(const WheelSpeeds& target, float lifetime_s, const proto::FrameView& view,
                         const PeerAddress& from) {
  if (estop_latched_) {
    reply_nack(view, Error::kEstopLatched, from, 0);
    return;
  }
  if (faults_ & proto::fault::kLowBattery) {
    reply_nack(view, Error::kLowBattery, from, 0);
    return;
  }
  motion_target_ = target;
  motion_active_ = true;
  last_command_us_ = hal_.now_us();
  motion_expiry_us_ = last_command_us_ + seconds_to_us(lifetime_s);
  set_fault(proto::fault::kFailsafeTimeout | proto::fault::kCommandExpired, false);
}

// ------------------------------------------------------------------------------------ control

void Robot::step() {
  const uint64_t now = hal_.now_us();
  const uint64_t period_us = kUsPerS / static_cast<uint64_t>(param(ParamId::kControlRateHz));
  if (now - last_control_us_ >= period_us) {
    // The real elapsed time, not the nominal period: the loop is polled and jitters.
    run_control(now, static_cast<float>(now - last_control_us_) * 1e-6f);
    last_control_us_ = now;
  }
  const float rate_hz = param(ParamId::kTelemetryRateHz);
  if (rate_hz > 0.0f && heard_host_ && now - last_telemetry_us_ >= static_cast<uint64_t>(1e6f / rate_hz)) {
    send_telemetry(now);
    last_telemetry_us_ = now;
  }
  nack_tokens_ = min(kNacksPerSecond, nack_tokens_ + kNacksPerSecond * 1e-6f * static_cast<float>(now - last_step_us_));
  last_step_us_ = now;
}

void Robot::run_control(uint64_t now_us, float dt_s) {
  int32_t counts[2] = {0, 0};
  hal_.read_encoders(&counts[0], &counts[1]);
  Wheel* wheels[2] = {&left_, &right_};
  float delta_rad[2];
  const float rad_per_count = 2.0f * kPi / param(ParamId::kEncoderCountsPerRev);
  for (int i = 0; i < 2; ++i) {
    wheels[i]->speed.update(counts[i], now_us);
    // Modulo 2^32: the counts wrap, and signed overflow would be undefined.
    const int32_t delta = static_cast<int32_t>(static_cast<uint32_t>(counts[i]) -
                                               static_cast<uint32_t>(wheels[i]->last_count));
    delta_rad[i] = static_cast<float>(delta) * rad_per_count;
    wheels[i]->last_count = counts[i];
  }
  odometry_.update(delta_rad[0], delta_rad[1], geometry_);
  update_battery(dt_s);

  const bool at_rest = abs(left_.speed.speed_rad_s()) < kAtRestRadS && abs(right_.speed.speed_rad_s()) < kAtRestRadS;
  if (estop_latched_) {
    start_ramps_at_measured_speed();
    // Short brake until the wheels stand, then off: braking costs no battery, coasting is longer.
    if (at_rest) {
      hal_.set_motor_duty(0.0f, 0.0f);
    } else {
      hal_.brake_motors();
    }
    state_ = proto::RobotState::kEstop;
    set_fault(proto::fault::kEstopLatched, true);
    return;
  }
  set_fault(proto::fault::kEstopLatched, false);

  const float target_scale = motion_target_update(now_us);
  const float accel = motion_active_ ? param(ParamId::kMaxWheelAccelRadS2) : param(ParamId::kFailsafeDecelRadS2);
  const float duty_left = left_.pid.step(motion_target_.left_rad_s * target_scale, left_.speed.speed_rad_s(), dt_s, accel);
  const float duty_right =
      right_.pid.step(motion_target_.right_rad_s * target_scale, right_.speed.speed_rad_s(), dt_s, accel);

  // failsafe_decel_rad_s2 bounds the setpoint's ramp, which the loop tracks with active drive;
  // once the ramp is at zero the wheels, which trail it, are short-braked until they stand,
  // instead of coasting (SPEC.md 8).
  // Only a stop brakes: a robot at rest that is pushed by hand is not fought.
  const bool ramp_done = left_.pid.setpoint_rad_s() == 0.0f && right_.pid.setpoint_rad_s() == 0.0f;
  if (motion_active_) stop_pending_ = true;
  if (!motion_active_ && ramp_done && at_rest) stop_pending_ = false;
  if (!motion_active_ && ramp_done && stop_pending_) {
    hal_.brake_motors();
  } else {
    hal_.set_motor_duty(duty_left, duty_right);
  }

  if (motion_active_) {
    state_ = proto::RobotState::kDriving;
  } else if (!ramp_done || stop_pending_) {
    state_ = proto::RobotState::kStopping;
  } else if (faults_ & proto::fault::kFailsafeTimeout) {
    state_ = proto::RobotState::kFailsafe;
  } else {
    state_ = proto::RobotState::kIdle;
  }
}

// The speed loops start their ramps from the measured wheel speeds, but never beyond the wheel speed
// limit: with a wrong encoder_counts_per_rev a wheel can measure thousands of rad/s, and a stop ramp
// from there would outlast the failsafe bound (found by the stateful fuzzer).
void Robot::start_ramps_at_measured_speed() {
  const float limit = param(ParamId::kMaxWheelSpeedRadS);
  Wheel* wheels[2] = {&left_, &right_};
  for (Wheel* w : wheels) w->pid.reset(clamp(w->speed.speed_rad_s(), -limit, limit));
}

// Ends motion when its command expired, the host went quiet, the link or the battery failed.
// Returns 1 while the commanded target stands, 0 once the robot must stop.
float Robot::motion_target_update(uint64_t now_us) {
  set_fault(proto::fault::kLinkDown, !hal_.link_up());
  if (!motion_active_) return 0.0f;
  if (now_us - last_command_us_ > seconds_to_us(param(ParamId::kFailsafeTimeoutS))) {
    set_fault(proto::fault::kFailsafeTimeout, true);
    motion_active_ = false;
  } else if (now_us > motion_expiry_us_) {
    set_fault(proto::fault::kCommandExpired, true);
    motion_active_ = false;
  } else if (!hal_.link_up() || (faults_ & proto::fault::kLowBattery)) {
    motion_active_ = false;
  }
  return motion_active_ ? 1.0f : 0.0f;
}

void Robot::update_battery(float dt_s) {
  const float volts = hal_.battery_v();
  const float cutoff = param(ParamId::kLowBatteryCutoffV);
  low_battery_s_ = volts < cutoff ? low_battery_s_ + dt_s : 0.0f;
  if (low_battery_s_ >= kLowBatteryHoldS) set_fault(proto::fault::kLowBattery, true);
  if (volts > cutoff + kLowBatteryHysteresisV) set_fault(proto::fault::kLowBattery, false);
}

// ------------------------------------------------------------------------------------ sending

template <class Message>
void Robot::send(const Message& message, const PeerAddress& to, bool sign) {
  uint8_t frame[proto::kMaxFrameSize];
  proto::Signing signing{&key_, kRobotLinkId, 0};
  if (sign && active_.has_key) {
    if (!keep_mark_ahead(&Config::tx_counter_mark, tx_counter_ + 1)) return;  // STORAGE_ERROR is flagged
    tx_counter_ += 1;
    signing.timestamp = tx_counter_;
  }
  const size_t size = proto::encode_frame(message, active_.robot_id, tx_seq_, sign && active_.has_key ? &signing : nullptr,
                                          frame, sizeof frame);
  if (size == 0) return;
  tx_seq_ = static_cast<uint16_t>(tx_seq_ + 1);
  hal_.send_packet(frame, size, to);
}

void Robot::reply_nack(const proto::FrameView& view, Error reason, const PeerAddress& to, uint64_t detail) {
  if (nack_tokens_ < 1.0f) return;  // at most kNacksPerSecond: no amplifier for floods
  nack_tokens_ -= 1.0f;
  proto::Nack nack;
  nack.nacked_msg_id = view.msg_id;
  nack.nacked_seq = view.seq;
  nack.reason = static_cast<uint8_t>(reason);
  nack.detail = detail;
  send(nack, to, true);
}

void Robot::reply_ack(const proto::FrameView& view, const PeerAddress& to) {
  proto::Ack ack;
  ack.acked_msg_id = view.msg_id;
  ack.acked_seq = view.seq;
  send(ack, to, true);
}

void Robot::reply_param(uint16_t param_id, const PeerAddress& to) {
  proto::ParamValue value;
  value.param_id = param_id;
  value.value = active_.param(static_cast<ParamId>(param_id));
  value.persisted = value.value == stored_.param(static_cast<ParamId>(param_id)) ? 1 : 0;
  send(value, to, true);
}

void Robot::send_telemetry(uint64_t now_us) {
  proto::Telemetry t;
  t.uptime_s_raw = uptime_ms();
  t.encoder_left = left_.last_count;
  t.encoder_right = right_.last_count;
  t.set_measured_left_rad_s(left_.speed.speed_rad_s());
  t.set_measured_right_rad_s(right_.speed.speed_rad_s());
  t.set_commanded_left_rad_s(left_.pid.setpoint_rad_s());
  t.set_commanded_right_rad_s(right_.pid.setpoint_rad_s());
  t.set_duty_left(left_.pid.duty());
  t.set_duty_right(right_.pid.duty());
  const Pose2D& pose = odometry_.pose();
  t.set_pose_x_m(pose.x_m);
  t.set_pose_y_m(pose.y_m);
  t.set_heading_rad(pose.heading_rad);
  t.set_battery_v(hal_.battery_v());
  t.rssi_dbm = hal_.rssi_dbm();
  t.state = static_cast<uint8_t>(state_);
  t.fault_flags = faults_;
  // Since the last accepted motion command (what the failsafe counts), or since boot.
  t.set_last_command_age_s(min(kMaxCommandAgeS, static_cast<float>(now_us - last_command_us_) * 1e-6f));
  send(t, telemetry_peer_, true);
}

}  // namespace firmware
}  // namespace floorloop
