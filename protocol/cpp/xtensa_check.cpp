// The codec as the robot firmware uses it, for the ESP8266 cross-compile check (make cross-size):
// a receive path (COBS deframer, frame decode with key and freshness, message reads) and a send
// path (signed TELEMETRY, ACK, NACK), behind extern "C" entry points so nothing is optimised away.
// Built with Debian's xtensa-lx106-elf-g++ (C headers only, no C++ library); not linked.

#include "floorloop/protocol/cobs.hpp"
#include "floorloop/protocol/codec.hpp"

namespace fp = floorloop::protocol;

namespace {
// Static instances must be constant-initialised: no global constructors on the chip.
fp::CobsDeframer<fp::kMaxFrameSize> g_deframer;
fp::FrameKey g_key;
fp::ReplayWindow g_replay;
}  // namespace

extern "C" {

void fl_set_key(const uint8_t key[fp::kKeySize]) { g_key.init(key); }

// Decodes one datagram; returns the error code and the twist or wheel speeds it carried.
int fl_receive(const uint8_t* datagram, size_t len, float* left_rad_s, float* right_rad_s) {
  fp::FrameView view;
  const fp::Error error = fp::decode_frame(datagram, len, &g_key, &g_replay, &view);
  if (error != fp::Error::kOk) return static_cast<int>(error);
  fp::SetWheelSpeeds wheels;
  fp::SetTwist twist;
  if (fp::read_message(view, &wheels)) {
    *left_rad_s = wheels.left_rad_s();
    *right_rad_s = wheels.right_rad_s();
  } else if (fp::read_message(view, &twist)) {
    *left_rad_s = twist.linear_m_s();
    *right_rad_s = twist.angular_rad_s();
  }
  return static_cast<int>(error);
}

// Feeds one serial byte; returns the decode result of a completed frame, or -1.
int fl_receive_serial_byte(uint8_t byte, float* left_rad_s, float* right_rad_s) {
  if (!g_deframer.push(byte)) return -1;
  return fl_receive(g_deframer.frame(), g_deframer.frame_size(), left_rad_s, right_rad_s);
}

size_t fl_send_telemetry(float measured_left_rad_s, float measured_right_rad_s, uint16_t seq,
                         uint64_t timestamp, uint8_t* out, size_t capacity) {
  fp::Telemetry telemetry;
  telemetry.set_measured_left_rad_s(measured_left_rad_s);
  telemetry.set_measured_right_rad_s(measured_right_rad_s);
  telemetry.set_battery_v(7.4f);
  const fp::Signing signing{&g_key, 0, timestamp};
  return fp::encode_frame(telemetry, 3, seq, &signing, out, capacity);
}

size_t fl_send_reply(uint8_t msg_id, uint16_t acked_seq, uint8_t reason, uint16_t seq,
                     uint64_t timestamp, uint8_t* out, size_t capacity) {
  const fp::Signing signing{&g_key, 0, timestamp};
  if (reason == 0) {
    fp::Ack ack;
    ack.acked_msg_id = msg_id;
    ack.acked_seq = acked_seq;
    return fp::encode_frame(ack, 3, seq, &signing, out, capacity);
  }
  fp::Nack nack;
  nack.nacked_msg_id = msg_id;
  nack.nacked_seq = acked_seq;
  nack.reason = reason;
  nack.detail = g_replay.floor();
  return fp::encode_frame(nack, 3, seq, &signing, out, capacity);
}

}  // extern "C"
