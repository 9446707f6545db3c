// The firmware core's command handling, failsafe, config and console, on the SITL HAL with a
// simulated motor per wheel; times are the robot's own clock.
#include <gtest/gtest.h>

#include <stdio.h>

#include <string>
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
  const uint64_t last_command_us = now_us_;
  uint64_t stopped_us = 0;
  for (int ms = 0; ms < 2000 && stopped_us == 0; ++ms) {
    run_for(0.001);
    if (sim_.hal().duty_left == 0.0f && sim_.hal().duty_right == 0.0f) stopped_us = now_us_;
  }
  ASSERT_NE(stopped_us, 0u);
  const double stop_after_s = static_cast<double>(stopped_us - last_command_us) * 1e-6;
  // Timeout 0.3 s, then a controlled deceleration at 80 rad/s^2 from ~14 rad/s (~0.17 s).
  printf("failsafe: motors off %.3f s after the last command (timeout 0.300 s + deceleration)\n", stop_after_s);
  EXPECT_GT(stop_after_s, 0.3);
  EXPECT_LT(stop_after_s, 0.3 + 0.25);
  EXPECT_TRUE(sim_.robot().fault_flags() & proto::fault::kFailsafeTimeout);
  EXPECT_EQ(sim_.robot().state(), proto::RobotState::kFailsafe);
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
