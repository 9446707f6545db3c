// The hardware abstraction the firmware core runs on: everything that reaches hardware goes
// through here. Boards implement it (esp8266/ on the Arduino core, sitl/ on Linux).
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "core/version.hpp"

namespace floorloop {
namespace firmware {

// Where a packet came from or goes to: an IPv4 address and UDP port (host byte order).
struct PeerAddress {
  uint32_t ip;
  uint16_t port;
};

class Hal {
 public:
  // Monotonic time since boot.
  virtual uint64_t now_us() = 0;
  // Signed PWM duty per wheel in [-1, 1]; positive drives the robot forward.
  virtual void set_motor_duty(float left, float right) = 0;
  // Short brake on both motors (L293D, enable high: both inputs of a channel at one level), until the next
  // set_motor_duty: the back-EMF current stops the wheels faster than coasting at duty 0. A
  // board whose driver cannot brake leaves this default, which coasts.
  virtual void brake_motors() { set_motor_duty(0.0f, 0.0f); }
  // Cumulative quadrature counts; positive counts forward. They wrap as int32_t.
  virtual void read_encoders(int32_t* left, int32_t* right) = 0;
  virtual float battery_v() = 0;
  // Wi-Fi signal strength; 0 when unknown.
  virtual int8_t rssi_dbm() = 0;
  // False while the board's packet link is down (Wi-Fi lost): the core stops the motors.
  virtual bool link_up() = 0;
  // The persistent configuration blob; read returns the bytes stored (0 when none).
  virtual size_t storage_read(uint8_t* data, size_t capacity) = 0;
  virtual bool storage_write(const uint8_t* data, size_t len) = 0;
  virtual void send_packet(const uint8_t* data, size_t len, const PeerAddress& to) = 0;
  // A line of text for the serial console (no trailing newline).
  virtual void log(const char* line) = 0;
  // The version IDENTITY reports: the one this build is, unless the board runs another image (SITL
  // after an emulated OTA update reports the version the flashed image carries).
  virtual FirmwareVersion firmware_version() { return {kFirmwareMajor, kFirmwareMinor, kFirmwarePatch}; }

 protected:
  ~Hal() = default;
};

}  // namespace firmware
}  // namespace floorloop
