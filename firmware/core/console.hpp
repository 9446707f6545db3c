// The serial console: a line protocol for people at a terminal and for `floorloop provision`.
//
//   show                      the configuration; secrets print as "(set)" or "(unset)", never their value
//   set <name> <value>        robot_id, ssid, password, ip, gateway, netmask, key (64 hex digits),
//                             or a parameter by its table name (SI units)
//   save                      persist the configuration
//   reboot                    restart (after save, to apply network settings)
//   help
//
// Every command answers with lines ending in one "ok" or "error: <why>" line.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "core/hal.hpp"
#include "core/robot.hpp"

namespace floorloop {
namespace firmware {

class Console {
 public:
  static constexpr size_t kMaxLine = 160;

  Console(Robot& robot, Hal& hal) : robot_(robot), hal_(hal) {}

  // Bytes from the serial port; runs each complete line (CR, LF or CRLF ends a line).
  void feed(const uint8_t* data, size_t len);
  // True once "reboot" was given; the board restarts.
  bool reboot_requested() const { return reboot_requested_; }

 private:
  void execute(char* line);
  void show();
  bool set(const char* name, const char* value);
  void reply(const char* text);

  Robot& robot_;
  Hal& hal_;
  char line_[kMaxLine + 1] = {};
  size_t length_ = 0;
  bool overlong_ = false;
  bool reboot_requested_ = false;
};

// Dotted quad <-> host-order IPv4; false for anything else.
bool parse_ipv4(const char* text, uint32_t* out);
void format_ipv4(uint32_t ip, char* out, size_t capacity);

}  // namespace firmware
}  // namespace floorloop
