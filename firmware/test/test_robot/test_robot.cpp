// The firmware core's command handling, failsafe, config and console, on the SITL HAL with a
// simulated motor per wheel; times are the robot's own clock.
#include <gtest/gtest.h>

#include <stdio.h>

#include <string>
#include <utility>
#include <vector>

#include "../robot_fixture.hpp"
#include "core/console.hpp"

namespace {

using namespace robot_test;

TEST_F(RobotTest, TwistDrivesTheWheelsAndTelemetryFollowsTheSetpoint) {
  send(twist(0.2f, 0.0f, 1.0f));
  for (int i = 0; i < 8; ++i) {  // heartbeat every 100 ms, well inside the failsafe timeout
    run_for(0.1);
    send(twist(0.2f, 0.0f, 1.0f));
  }
  const float expected_rad_s = 0.2f / proto::kParams[8].default_value;  // wheel_radius_m
  EXPECT_NEAR(sim_.robot().measured().left_rad_s, expected_rad_s, 0.05f * expected_rad_s);
  EXPECT_NEAR(sim_.robot().measured().right_rad_s, expected_rad_s, 0.05f * expected_rad_s);
  EXPECT_EQ(sim_.robot().state(), proto::RobotState::kDriving);
  auto telemetry = replies_of(proto::Telemetry::kId);
  ASSERT_GE(telemetry.size(), 10u);  // 20 Hz for 0.8 s
  proto::Telemetry last;
  ASSERT_TRUE(proto::read_message(telemetry.back(), &last));
  EXPECT_NEAR(last.commanded_left_rad_s(), expected_rad_s, 0.01);
  EXPECT_NEAR(last.measured_left_rad_s(), expected_rad_s, 0.05 * expected_rad_s);
  EXPECT_GT(last.pose_x_m(), 0.1);
  printf("twist 0.2 m/s: wheels %.3f / %.3f rad/s (setpoint %.3f), odometry x %.3f m after 0.8 s\n",
         sim_.robot().measured().left_rad_s, sim_.robot().measured().right_rad_s, expected_rad_s, last.pose_x_m());
}

TEST_F(RobotTest, FailsafeStopsTheMotorsWhenCommandsStop) {
  send(twist(0.3f, 0.0f, 5.0f));
  run_for(0.25);
  send(twist(0.3f, 0.0f, 5.0f));
  const double rest_after_s = time_to_rest(2.0);
  ASSERT_GT(rest_after_s, 0.0);
  // Timeout 0.3 s, then the ramp at 80 rad/s^2 from ~14 rad/s (~0.17 s) and the brake.
  printf("failsafe: wheels at rest %.3f s after the last command (timeout 0.300 s + deceleration)\n", rest_after_s);
  EXPECT_GT(rest_after_s, 0.3);
  EXPECT_LT(rest_after_s, 0.3 + 0.25);
  run_for(0.05);  // the estimate reads at rest a little after the wheel stands
  EXPECT_TRUE(sim_.robot().fault_flags() & proto::fault::kFailsafeTimeout);
  EXPECT_EQ(sim_.robot().state(), proto::RobotState::kFailsafe);
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
  EXPECT_FALSE(sim_.hal().brake) << "the brake is released once the wheels stand";
}

TEST_F(RobotTest, SignedPingsKeepTheLinkButNotTheWheels) {
  send(twist(0.3f, 0.0f, 10.0f));  // a long lifetime: only the failsafe can end it
  run_for(0.25);
  const float speed_rad_s = left_.speed_rad_s;
  send(twist(0.3f, 0.0f, 10.0f));
  double at_rest_s = -1.0;
  proto::Ping ping;
  for (int ms = 0; ms <= 2000 && at_rest_s < 0.0; ++ms) {
    if (ms % 50 == 0) send(ping);  // the heartbeat of a host whose control loop hung
    run_for(0.001);
    if (left_.speed_rad_s == 0.0f && right_.speed_rad_s == 0.0f) at_rest_s = ms * 1e-3;
  }
  const double decel_s = speed_rad_s / proto::kParams[12].default_value;  // failsafe_decel_rad_s2
  printf("pings every 50 ms, no motion command: wheels at rest after %.3f s (from %.1f rad/s; timeout 0.300 s "
         "+ ramp %.3f s)\n", at_rest_s, speed_rad_s, decel_s);
  ASSERT_GT(at_rest_s, 0.0) << "signed PINGs held off the failsafe";
  EXPECT_LT(at_rest_s, 0.3 + decel_s + 0.05);
  EXPECT_TRUE(sim_.robot().fault_flags() & proto::fault::kFailsafeTimeout);
  EXPECT_FALSE(replies_of(proto::Pong::kId).empty()) << "the link itself stays up";
}

TEST_F(RobotTest, ExpiredCommandStopsEvenWithHeartbeats) {
  send(twist(0.2f, 0.0f, 0.1f));
  proto::Ping ping;
  for (int i = 0; i < 10; ++i) {
    run_for(0.05);
    send(ping);  // signed: keeps the link alive but is no motion command
  }
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
  EXPECT_TRUE(sim_.robot().fault_flags() & proto::fault::kCommandExpired);
  EXPECT_FALSE(sim_.robot().fault_flags() & proto::fault::kFailsafeTimeout);
}

TEST_F(RobotTest, EmergencyStopLatchesUntilCleared) {
  send(twist(0.2f, 0.0f, 1.0f));
  run_for(0.1);
  replies();
  send(proto::Estop{});
  EXPECT_EQ(replies_of(proto::Ack::kId).size(), 1u);
  run_for(0.01);
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
  EXPECT_EQ(sim_.robot().state(), proto::RobotState::kEstop);
  send(twist(0.2f, 0.0f, 1.0f));
  EXPECT_EQ(only_nack().reason, static_cast<uint8_t>(proto::Error::kEstopLatched));
  run_for(0.05);
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
  send(proto::ClearEstop{});
  run_for(0.05);
  EXPECT_EQ(sim_.hal().duty_left, 0.0f) << "clearing must not restart motion";
  send(twist(0.2f, 0.0f, 1.0f));
  run_for(0.05);
  EXPECT_NE(sim_.hal().duty_left, 0.0f);
}

TEST_F(RobotTest, UnsignedMotionIsRefusedAndDoesNotMove) {
  send(twist(0.2f, 0.0f, 1.0f), /*sign=*/false);
  EXPECT_EQ(only_nack().reason, static_cast<uint8_t>(proto::Error::kAuthRequired));
  run_for(0.1);
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
}

TEST_F(RobotTest, ForgedFutureTimestampDoesNotLockOutTheHost) {
  proto::FrameKey wrong;
  uint8_t other[proto::kKeySize] = {9};
  wrong.init(other);
  receive(frame(twist(0.2f, 0.0f, 1.0f), 1000000000000ull, true, kRobotId, &wrong));
  EXPECT_EQ(only_nack().reason, static_cast<uint8_t>(proto::Error::kBadTag));
  send(twist(0.2f, 0.0f, 1.0f));
  run_for(0.05);
  EXPECT_NE(sim_.hal().duty_left, 0.0f);
}

TEST_F(RobotTest, ReplayIsRefusedAcrossAReboot) {
  const auto accepted = frame(proto::Stop{}, 5000);
  receive(accepted);
  EXPECT_EQ(replies_of(proto::Ack::kId).size(), 1u);
  sim_.boot();  // power cycle: only the flash survives
  robot_stream_ = proto::ReplayWindow();  // the host's view of the robot's stream restarts too
  receive(accepted);
  const proto::Nack nack = only_nack();
  EXPECT_EQ(nack.reason, static_cast<uint8_t>(proto::Error::kReplayed));
  EXPECT_GE(nack.detail, 5000u + proto::kReplayReserve);  // the floor the host must continue above
  receive(frame(proto::Stop{}, nack.detail + 1));
  EXPECT_EQ(replies_of(proto::Ack::kId).size(), 1u);
}

TEST_F(RobotTest, FramesForOtherRobotsAreIgnoredAndBroadcastDiscoverIsAnswered) {
  send(twist(0.2f, 0.0f, 1.0f), true, kRobotId + 1);
  EXPECT_TRUE(replies().empty());
  proto::Discover discover;
  discover.nonce = 77;
  send(discover, /*sign=*/false, proto::kBroadcastRobotId);
  auto identities = replies_of(proto::Identity::kId);
  ASSERT_EQ(identities.size(), 1u);
  proto::Identity identity;
  ASSERT_TRUE(proto::read_message(identities[0], &identity));
  EXPECT_EQ(identity.nonce, 77u);
  EXPECT_EQ(identity.robot_id, kRobotId);
  EXPECT_EQ(identity.boot_count, 1u);
}

TEST_F(RobotTest, ParametersPersistOnlyOnRequest) {
  const std::vector<uint8_t> before = sim_.hal().storage;
  proto::SetParam set;
  set.param_id = static_cast<uint16_t>(proto::ParamId::kPidKp);
  set.value = 0.03f;
  send(set);
  auto values = replies_of(proto::ParamValue::kId);
  ASSERT_EQ(values.size(), 1u);
  proto::ParamValue value;
  ASSERT_TRUE(proto::read_message(values[0], &value));
  EXPECT_EQ(value.value, 0.03f);
  EXPECT_EQ(value.persisted, 0);
  fw::Config stored = fw::default_config();
  ASSERT_EQ(fw::deserialize_config(sim_.hal().storage.data(), sim_.hal().storage.size(), &stored),
            fw::ConfigStatus::kLoaded);
  EXPECT_NE(stored.param(proto::ParamId::kPidKp), 0.03f);
  set.persist = 1;
  send(set);
  ASSERT_TRUE(proto::read_message(replies_of(proto::ParamValue::kId).at(0), &value));
  EXPECT_EQ(value.persisted, 1);
  sim_.boot();
  EXPECT_EQ(sim_.robot().config().param(proto::ParamId::kPidKp), 0.03f);
  robot_stream_ = proto::ReplayWindow();
  timestamp_ = sim_.robot().config().rx_replay_mark;  // as a host does after NACK(REPLAYED)
  set.param_id = 999;
  send(set);
  EXPECT_EQ(only_nack().reason, static_cast<uint8_t>(proto::Error::kUnknownParam));
  set.param_id = static_cast<uint16_t>(proto::ParamId::kWheelRadiusM);
  set.value = 5.0f;
  send(set);
  EXPECT_EQ(only_nack().reason, static_cast<uint8_t>(proto::Error::kInvalidParamValue));
}

TEST_F(RobotTest, LowBatteryStopsAndRefusesMotion) {
  send(twist(0.2f, 0.0f, 2.0f));
  run_for(0.1);
  sim_.hal().battery = 6.0f;
  for (int i = 0; i < 10; ++i) {
    run_for(0.1);
    send(twist(0.2f, 0.0f, 2.0f));
  }
  EXPECT_TRUE(sim_.robot().fault_flags() & proto::fault::kLowBattery);
  proto::Nack refusal;
  ASSERT_TRUE(proto::read_message(replies_of(proto::Nack::kId).back(), &refusal));
  EXPECT_EQ(refusal.nacked_msg_id, proto::SetTwist::kId);
  EXPECT_EQ(refusal.reason, static_cast<uint8_t>(proto::Error::kLowBattery));
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
}

TEST_F(RobotTest, GarbageFloodNeverMovesAndGenuineFramesStillWork) {
  uint32_t state = 12345;
  const auto next = [&state] { return state = state * 1664525u + 1013904223u; };
  for (int i = 0; i < 20000; ++i) {
    if (i % 2 == 0) {  // intact but unsigned motion: answerable (AUTH_REQUIRED), so NACKed
      send(twist(0.2f, 0.0f, 1.0f), /*sign=*/false);
      continue;
    }
    uint8_t junk[64];
    const size_t n = 1 + (next() >> 8) % (sizeof junk - 1);
    for (size_t j = 0; j < n; ++j) junk[j] = static_cast<uint8_t>(next() >> 24);
    junk[0] = proto::kMagic;
    sim_.robot().handle_packet(junk, n, kHost);
  }
  run_for(0.01);
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
  // The bucket starts full (20) and no time passed during the flood: exactly 20 answers.
  EXPECT_EQ(replies_of(proto::Nack::kId).size(), 20u) << "NACKs are rate limited";
  send(twist(0.2f, 0.0f, 1.0f));
  run_for(0.05);
  EXPECT_NE(sim_.hal().duty_left, 0.0f);
}

TEST_F(RobotTest, NothingIsActedOnWhileTheReplayMarkCannotBeStored) {
  sim_.hal().storage_fails = true;
  send(twist(0.2f, 0.0f, 1.0f));
  run_for(0.05);
  EXPECT_EQ(sim_.hal().duty_left, 0.0f) << "acted on a frame whose replay mark is not in flash";
  EXPECT_TRUE(sim_.robot().fault_flags() & proto::fault::kStorageError);
  EXPECT_TRUE(replies().empty()) << "a signed answer needs a stored transmit mark too";
  sim_.hal().storage_fails = false;
  send(twist(0.2f, 0.0f, 1.0f));
  run_for(0.05);
  EXPECT_NE(sim_.hal().duty_left, 0.0f);
}

TEST_F(RobotTest, EmergencyStopCutsTheMotorsAtOnce) {
  send(twist(0.3f, 0.0f, 1.0f));
  run_for(0.3);
  ASSERT_NE(sim_.hal().duty_left, 0.0f);
  send(proto::Estop{});  // no control step in between
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
  EXPECT_EQ(sim_.hal().duty_right, 0.0f);
}

TEST_F(RobotTest, EncoderCountsMayWrap) {
  encoder_offset_ = 2147483647u - 1000u;  // about a quarter second of driving below INT32_MAX
  run_for(0.001);
  sim_.boot();
  timestamp_ = sim_.robot().config().rx_replay_mark;
  for (int i = 0; i < 10; ++i) {
    send(twist(0.2f, 0.0f, 1.0f));
    run_for(0.1);
  }
  EXPECT_LT(sim_.hal().encoder_left, 0) << "the count has wrapped";
  EXPECT_GT(sim_.robot().pose().x_m, 0.1f);
  EXPECT_LT(sim_.robot().pose().x_m, 0.3f);
}

// From 8 rad/s, STOP: the setpoint ramps at failsafe_decel_rad_s2 (0.1 s), then the wheels are
// braked to rest, and the robot reports STOPPING until they stand.
TEST_F(RobotTest, StopBrakesTheWheelsToRestAndReportsStoppingUntilThen) {
  const auto time_from_8_rad_s = [this](bool can_brake) {
    proto::SetWheelSpeeds wheels;
    wheels.set_left_rad_s(8.0f);
    wheels.set_right_rad_s(8.0f);
    wheels.set_lifetime_s(1.0f);
    for (int i = 0; i < 5; ++i) {
      send(wheels);
      run_for(0.1);
    }
    EXPECT_NEAR(left_.speed_rad_s, 8.0f, 0.3f);
    send(proto::Stop{});
    double rest_s = -1.0, stopping_until_s = 0.0;
    for (int ms = 1; ms <= 1000 && rest_s < 0.0; ++ms) {
      if (!can_brake) sim_.hal().brake = false;  // a driver that can only coast
      run_for(0.001);
      if (sim_.robot().state() == proto::RobotState::kStopping) stopping_until_s = ms * 1e-3;
      if (left_.speed_rad_s == 0.0f && right_.speed_rad_s == 0.0f) rest_s = ms * 1e-3;
    }
    run_for(0.1);
    EXPECT_EQ(sim_.robot().state(), proto::RobotState::kIdle);
    printf("STOP from 8 rad/s (%s): wheels at rest after %.3f s, STOPPING reported until %.3f s\n",
           can_brake ? "brake" : "coast", rest_s, stopping_until_s);
    return std::make_pair(rest_s, stopping_until_s);
  };
  const auto braked = time_from_8_rad_s(true);
  const auto coasted = time_from_8_rad_s(false);
  ASSERT_GT(braked.first, 0.0);
  EXPECT_LT(braked.first, 0.1 + 0.06) << "ramp 0.1 s, then the brake";
  EXPECT_LT(braked.first, coasted.first);
  // STOPPING holds while a wheel still turns (the estimate lags the wheel by a few ms).
  EXPECT_GE(braked.second, braked.first - 0.005);
  EXPECT_LT(braked.second, braked.first + 0.06);
}

TEST_F(RobotTest, ReplayedDetailIsWhatTheStreamMustExceed) {
  receive(frame(proto::Stop{}, 5000));
  replies();
  receive(frame(proto::Stop{}, 4000));  // the same stream, older
  EXPECT_EQ(only_nack().detail, 5000u) << "max(floor, the stream's last)";
  sim_.boot();
  robot_stream_ = proto::ReplayWindow();
  receive(frame(proto::Stop{}, 6000));  // after a reboot: below the stored mark
  const proto::Nack nack = only_nack();
  EXPECT_EQ(nack.reason, static_cast<uint8_t>(proto::Error::kReplayed));
  EXPECT_EQ(nack.detail, sim_.robot().config().rx_replay_mark) << "the floor: the mark stored before the reboot";
  EXPECT_EQ(nack.detail, 5000u + proto::kReplayReserve);
}

// Every run of a host that picks a new link id takes a slot; the least recently used stream
// leaves the table, and the floor rises to its last timestamp so its frames stay refused.
TEST_F(RobotTest, NewStreamsEvictTheLeastRecentlyUsedWithoutReopeningIt) {
  const auto on_link = [this](uint8_t link, uint64_t timestamp) {
    uint8_t out[proto::kMaxFrameSize];
    const proto::Signing signing{&host_key_, link, timestamp};
    const size_t n = proto::encode_frame(proto::Stop{}, kRobotId, seq_++, &signing, out, sizeof out);
    return std::vector<uint8_t>(out, out + n);
  };
  std::vector<std::vector<uint8_t>> first_frames;
  for (uint8_t run = 1; run <= 8; ++run) {  // eight host runs, each on a link of its own
    first_frames.push_back(on_link(run, 1000 * run));
    receive(first_frames.back());
    EXPECT_EQ(replies_of(proto::Ack::kId).size(), 1u) << "run " << int(run) << " locked out";
  }
  receive(first_frames[0]);  // link 1, evicted: its old frame is at or below the floor now
  proto::Nack nack = only_nack();
  EXPECT_EQ(nack.reason, static_cast<uint8_t>(proto::Error::kReplayed));
  EXPECT_EQ(nack.detail, 5000u) << "the table holds links 5-8, the newest evicted (link 4) set the floor";
  receive(on_link(1, 1500));  // a fresh-looking timestamp on the evicted link: still below the floor
  EXPECT_EQ(only_nack().reason, static_cast<uint8_t>(proto::Error::kReplayed));
  receive(on_link(6, 6001));  // a tracked stream continues
  EXPECT_EQ(replies_of(proto::Ack::kId).size(), 1u);
}

// The ESP8266 board sets STATIC_IP_REJECTED at boot when WiFi.config() or the check before it
// refused the stored address (esp8266/main.cpp): TELEMETRY carries it, and the control loop's own
// fault handling leaves it set until the next boot.
TEST_F(RobotTest, BoardFaultsShowInTelemetryUntilTheNextBoot) {
  sim_.robot().set_board_fault(proto::fault::kStaticIpRejected, true);
  send(proto::Ping{});  // a signed frame: telemetry starts
  send(twist(0.2f, 0.0f, 0.2f));
  run_for(0.6);  // drives, the command expires, the robot stops
  auto telemetry = replies_of(proto::Telemetry::kId);
  ASSERT_GE(telemetry.size(), 10u);
  for (const auto& view : telemetry) {
    proto::Telemetry t;
    ASSERT_TRUE(proto::read_message(view, &t));
    EXPECT_TRUE(t.fault_flags & proto::fault::kStaticIpRejected);
  }
  proto::Telemetry last;
  ASSERT_TRUE(proto::read_message(telemetry.back(), &last));
  EXPECT_TRUE(last.fault_flags & proto::fault::kCommandExpired);
  printf("board fault in %zu TELEMETRY frames, last fault_flags 0x%04x\n", telemetry.size(),
         static_cast<unsigned>(last.fault_flags));
  sim_.boot();
  EXPECT_FALSE(sim_.robot().fault_flags() & proto::fault::kStaticIpRejected);
}

TEST(ProvisioningTest, ConfigDefaultsClearsOnceAConfigIsStored) {
  fw::sitl::SitlRobot sim;
  sim.boot();  // empty flash
  EXPECT_TRUE(sim.robot().fault_flags() & proto::fault::kConfigDefaults);
  const auto type = [&sim](const std::string& line) {
    const std::string text = line + "\n";
    sim.console().feed(reinterpret_cast<const uint8_t*>(text.data()), text.size());
  };
  type("set robot_id 7");
  type("set key " + std::string(64, 'b'));
  EXPECT_TRUE(sim.robot().fault_flags() & proto::fault::kConfigDefaults) << "not stored yet";
  type("save");
  EXPECT_FALSE(sim.robot().fault_flags() & proto::fault::kConfigDefaults);
  sim.boot();
  EXPECT_FALSE(sim.robot().fault_flags() & proto::fault::kConfigDefaults);
  EXPECT_EQ(sim.robot().config().robot_id, 7);
}

TEST(ProvisioningTest, AnUnprovisionedRobotSaysSoInItsIdentity) {
  fw::sitl::SitlRobot sim;
  sim.boot();
  const auto identity_of = [&sim](uint8_t robot_id) {
    proto::Discover discover;
    uint8_t out[proto::kMaxFrameSize];
    const size_t n = proto::encode_frame(discover, robot_id, 0, nullptr, out, sizeof out);
    sim.robot().handle_packet(out, n, kHost);
    proto::Identity identity;
    EXPECT_EQ(sim.hal().outbox.size(), 1u);
    if (sim.hal().outbox.empty()) return identity;
    proto::FrameView view;
    const auto& data = sim.hal().outbox.back().data;
    EXPECT_EQ(proto::decode_frame(data.data(), data.size(), nullptr, nullptr, &view), proto::Error::kOk);
    EXPECT_TRUE(proto::read_message(view, &identity));
    sim.hal().outbox.clear();
    return identity;
  };
  const proto::Identity fresh = identity_of(proto::kBroadcastRobotId);
  EXPECT_EQ(fresh.robot_id, 0);
  EXPECT_TRUE(fresh.capabilities & proto::capability::kUnprovisioned);
  const std::string text = "set robot_id 0\nset key " + std::string(64, 'c') + "\nsave\n";
  sim.console().feed(reinterpret_cast<const uint8_t*>(text.data()), text.size());
  const proto::Identity provisioned = identity_of(proto::kBroadcastRobotId);
  EXPECT_EQ(provisioned.robot_id, 0) << "0 is a valid id once provisioned";
  EXPECT_FALSE(provisioned.capabilities & proto::capability::kUnprovisioned);
}

TEST(ConfigTest, RoundTripAndCorruption) {
  fw::Config config = fw::default_config();
  config.robot_id = 4;
  snprintf(config.network.ssid, sizeof config.network.ssid, "factory");
  config.rx_replay_mark = 123456789;
  uint8_t blob[fw::kConfigBlobSize];
  ASSERT_EQ(fw::serialize_config(config, blob, sizeof blob), fw::kConfigBlobSize);
  fw::Config loaded = fw::default_config();
  ASSERT_EQ(fw::deserialize_config(blob, sizeof blob, &loaded), fw::ConfigStatus::kLoaded);
  EXPECT_EQ(loaded.robot_id, 4);
  EXPECT_STREQ(loaded.network.ssid, "factory");
  EXPECT_EQ(loaded.rx_replay_mark, 123456789u);
  EXPECT_EQ(fw::deserialize_config(blob, 0, &loaded), fw::ConfigStatus::kMissing);
  EXPECT_EQ(fw::deserialize_config(blob, sizeof blob - 1, &loaded), fw::ConfigStatus::kCorrupt);
  for (size_t i = 0; i < sizeof blob; ++i) {
    blob[i] ^= 0x10;
    EXPECT_NE(fw::deserialize_config(blob, sizeof blob, &loaded), fw::ConfigStatus::kLoaded) << "byte " << i;
    blob[i] ^= 0x10;
  }
}

TEST(ConfigTest, CorruptFlashBootsWithDefaultsAndSaysSo) {
  fw::sitl::SitlRobot sim;
  sim.hal().storage.assign(fw::kConfigBlobSize, 0xAB);
  sim.boot();
  EXPECT_TRUE(sim.robot().fault_flags() & proto::fault::kConfigDefaults);
  EXPECT_TRUE(sim.robot().fault_flags() & proto::fault::kNoKey);
  EXPECT_EQ(sim.robot().config().param(proto::ParamId::kFailsafeTimeoutS), 0.3f);
  sim.boot();  // the first boot wrote a valid blob (defaults, boot count 1)
  EXPECT_FALSE(sim.robot().fault_flags() & proto::fault::kConfigDefaults);
  EXPECT_EQ(sim.robot().config().boot_count, 2u);
}

TEST_F(RobotTest, ConsoleSetsShowsAndSavesWithoutPrintingSecrets) {
  EXPECT_EQ(console("set ssid factory-floor").back(), "ok");
  EXPECT_EQ(console("set password hunter2secret").back(), "ok");
  EXPECT_EQ(console("set ip 192.168.10.23").back(), "ok");
  EXPECT_EQ(console("set key " + std::string(64, 'a')).back(), "ok");
  EXPECT_EQ(console("set failsafe_timeout_s 0.5").back(), "ok");
  EXPECT_EQ(console("set failsafe_timeout_s 50").back(), "error: value outside the parameter's range");
  EXPECT_EQ(console("set ip 300.1.1.1").back(), "error: invalid value");
  EXPECT_EQ(console("set robot_id 255").back(), "error: invalid value");
  EXPECT_EQ(console("frobnicate").back(), "error: unknown command (try help)");
  EXPECT_EQ(console(std::string(500, 'x')).back(), "error: line too long");
  std::string shown;
  for (const auto& line : console("show")) shown += line + "\n";
  EXPECT_NE(shown.find("ssid factory-floor"), std::string::npos);
  EXPECT_NE(shown.find("ip 192.168.10.23"), std::string::npos);
  EXPECT_NE(shown.find("failsafe_timeout_s 0.5"), std::string::npos);
  EXPECT_NE(shown.find("password (set)"), std::string::npos);
  EXPECT_EQ(shown.find("hunter2"), std::string::npos);
  EXPECT_EQ(shown.find("aaaa"), std::string::npos);
  EXPECT_EQ(console("save").back(), "ok");
  sim_.boot();
  EXPECT_STREQ(sim_.robot().config().network.ssid, "factory-floor");
  EXPECT_EQ(sim_.robot().config().network.ip, 0xC0A80A17u);
  EXPECT_EQ(sim_.robot().config().param(proto::ParamId::kFailsafeTimeoutS), 0.5f);
}

TEST(ConsoleTest, ParsesAndFormatsIpv4) {
  uint32_t ip = 0;
  EXPECT_TRUE(fw::parse_ipv4("10.0.0.255", &ip));
  EXPECT_EQ(ip, 0x0A0000FFu);
  for (const char* bad : {"", "1.2.3", "1.2.3.4.5", "1..2.3", "256.1.1.1", "1.2.3.4x", "a.b.c.d", "1.2.3.0004"}) {
    EXPECT_FALSE(fw::parse_ipv4(bad, &ip)) << bad;
  }
  char text[16];
  fw::format_ipv4(0xC0A80132u, text, sizeof text);
  EXPECT_STREQ(text, "192.168.1.50");
}

}  // namespace

// Found by the stateful fuzzer: with an in-range but wrong encoder_counts_per_rev a wheel measures
// thousands of rad/s, and a stop ramp started there (after ESTOP and CLEAR_ESTOP) drove the wheels
// long past the failsafe bound. The ramp starts at most at the wheel speed limit.
TEST_F(RobotTest, AWrongCountsPerRevStillStopsWithinTheFailsafeBound) {
  proto::SetParam set;
  set.param_id = static_cast<uint16_t>(proto::ParamId::kEncoderCountsPerRev);
  set.value = 1.0f;
  send(set);
  ASSERT_EQ(replies_of(proto::ParamValue::kId).size(), 1u);
  proto::SetWheelSpeeds wheels;
  wheels.set_left_rad_s(8.0f);
  wheels.set_right_rad_s(-8.0f);
  wheels.set_lifetime_s(0.5f);
  send(wheels);
  run_for(0.2);
  send(proto::Estop{});
  run_for(0.005);
  send(proto::ClearEstop{});
  const fw::Config defaults = fw::default_config();
  const double bound_s = defaults.param(proto::ParamId::kFailsafeTimeoutS) +
                         defaults.param(proto::ParamId::kMaxWheelSpeedRadS) /
                             defaults.param(proto::ParamId::kFailsafeDecelRadS2) + 0.1;
  const double rest_s = time_to_rest(3.0);
  printf("counts per rev 1: wheels at rest %.3f s after CLEAR_ESTOP (bound %.3f s)\n", rest_s, bound_s);
  ASSERT_GT(rest_s, 0.0);
  EXPECT_LT(rest_s, bound_s);
}
