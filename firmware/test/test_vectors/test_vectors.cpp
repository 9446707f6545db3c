// The command handler against the shared protocol vectors (protocol/vectors/).
#include <gtest/gtest.h>

#include "../robot_fixture.hpp"
#include "shared_vectors.hpp"

namespace {

using namespace robot_test;

// Every host-to-robot vector gets its documented answer; every robot-to-host one is refused.
TEST_F(RobotTest, AnswersEverySharedVector) {
  const struct { const char* message; uint8_t reply; } answers[] = {
      {"DISCOVER", proto::Identity::kId}, {"PING", proto::Pong::kId}, {"SET_WHEEL_SPEEDS", 0},
      {"SET_TWIST", 0}, {"STOP", proto::Ack::kId}, {"ESTOP", proto::Ack::kId}, {"CLEAR_ESTOP", proto::Ack::kId},
      {"GET_PARAM", proto::ParamValue::kId}, {"SET_PARAM", proto::ParamValue::kId}};
  for (const auto& vector : shared_vectors::kValidVectors) {
    fw::sitl::SitlRobot robot;
    provision(robot);
    robot.boot();
    robot.robot().handle_packet(vector.frame.data, vector.frame.size, kHost);
    uint8_t expected = proto::Nack::kId;  // robot-to-host messages: WRONG_DIRECTION
    for (const auto& a : answers) {
      if (strcmp(a.message, vector.message) == 0) expected = a.reply;
    }
    auto& outbox = robot.hal().outbox;
    if (expected == 0) {
      EXPECT_TRUE(outbox.empty()) << vector.name;
      continue;
    }
    ASSERT_EQ(outbox.size(), 1u) << vector.name;
    proto::FrameView view;
    ASSERT_EQ(proto::decode_frame(outbox[0].data.data(), outbox[0].data.size(), &host_key_, nullptr, &view),
              proto::Error::kOk) << vector.name;
    EXPECT_EQ(view.msg_id, expected) << vector.name;
    // PONG and IDENTITY are signed when their request was; everything else a keyed robot sends is.
    const bool answers_in_kind = strcmp(vector.message, "PING") == 0 || strcmp(vector.message, "DISCOVER") == 0;
    EXPECT_EQ(view.is_signed, vector.is_signed || !answers_in_kind) << vector.name;
  }
}

TEST_F(RobotTest, InvalidVectorsNeverMoveTheRobot) {
  for (const auto& vector : shared_vectors::kInvalidVectors) {
    if (vector.before_count > 0) continue;  // stateful cases: their frame is invalid only after others
    receive(std::vector<uint8_t>(vector.frame.data, vector.frame.data + vector.frame.size));
  }
  run_for(0.1);
  EXPECT_EQ(sim_.hal().duty_left, 0.0f);
  EXPECT_EQ(sim_.hal().duty_right, 0.0f);
  // Nothing acknowledged or configured: refusals, and the PONG and telemetry that the one frame
  // that is valid for a keyed robot ("signed PING and no key") earns.
  for (const auto& reply : replies()) {
    EXPECT_NE(reply.msg_id, proto::Ack::kId);
    EXPECT_NE(reply.msg_id, proto::ParamValue::kId);
  }
}

}  // namespace
