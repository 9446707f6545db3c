#include "core/console.hpp"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

namespace floorloop {
namespace firmware {

namespace {

// Splits off the next space-separated word of *text, terminating it; "" when none is left.
char* next_word(char** text) {
  char* p = *text;
  while (*p == ' ' || *p == '\t') ++p;
  char* word = p;
  while (*p != '\0' && *p != ' ' && *p != '\t') ++p;
  if (*p != '\0') *p++ = '\0';
  *text = p;
  return word;
}

bool parse_hex_key(const char* text, uint8_t* key) {
  if (strlen(text) != 2 * proto::kKeySize) return false;
  for (size_t i = 0; i < proto::kKeySize; ++i) {
    char pair[3] = {text[2 * i], text[2 * i + 1], '\0'};
    char* end = nullptr;
    const long byte = strtol(pair, &end, 16);
    if (end != pair + 2) return false;
    key[i] = static_cast<uint8_t>(byte);
  }
  return true;
}

bool parse_robot_id(const char* text, uint8_t* id) {
  char* end = nullptr;
  const long value = strtol(text, &end, 10);
  if (end == text || *end != '\0' || value < 0 || value > 254) return false;
  *id = static_cast<uint8_t>(value);
  return true;
}

bool copy_text(const char* text, char* out, size_t capacity) {
  const size_t n = strlen(text);
  if (n >= capacity) return false;
  memcpy(out, text, n + 1);
  return true;
}

}  // namespace

bool parse_ipv4(const char* text, uint32_t* out) {
  uint32_t ip = 0;
  const char* p = text;
  for (int part = 0; part < 4; ++part) {
    if (*p < '0' || *p > '9') return false;
    uint32_t octet = 0;
    int digits = 0;
    while (*p >= '0' && *p <= '9' && digits < 4) {
      octet = octet * 10 + static_cast<uint32_t>(*p++ - '0');
      ++digits;
    }
    if (octet > 255 || digits > 3) return false;
    ip = (ip << 8) | octet;
    if (part < 3 && *p++ != '.') return false;
  }
  if (*p != '\0') return false;
  *out = ip;
  return true;
}

void format_ipv4(uint32_t ip, char* out, size_t capacity) {
  snprintf(out, capacity, "%u.%u.%u.%u", static_cast<unsigned>(ip >> 24), static_cast<unsigned>((ip >> 16) & 0xFF),
           static_cast<unsigned>((ip >> 8) & 0xFF), static_cast<unsigned>(ip & 0xFF));
}

void Console::feed(const uint8_t* data, size_t len) {
  for (size_t i = 0; i < len; ++i) {
    const char c = static_cast<char>(data[i]);
    if (c == '\r' || c == '\n') {
      if (overlong_) {
        reply("error: line too long");
      } else if (length_ > 0) {
        line_[length_] = '\0';
        execute(line_);
      }
      length_ = 0;
      overlong_ = false;
    } else if (length_ < kMaxLine) {
      line_[length_++] = c;
    } else {
      overlong_ = true;  // keep reading to the end of the line, then refuse it whole
    }
  }
}

void Console::reply(const char* text) { hal_.log(text); }

void Console::execute(char* line) {
  char* rest = line;
  const char* command = next_word(&rest);
  if (strcmp(command, "show") == 0) {
    show();
    reply("ok");
  } else if (strcmp(command, "set") == 0) {
    const char* name = next_word(&rest);
    while (*rest == ' ') ++rest;
    if (set(name, rest)) {
      robot_.apply_config();
      reply("ok");
    }
  } else if (strcmp(command, "save") == 0) {
    reply(robot_.save_config() ? "ok" : "error: storage write failed");
  } else if (strcmp(command, "reboot") == 0) {
    reboot_requested_ = true;
    reply("ok");
  } else if (strcmp(command, "help") == 0) {
    reply("commands: show | set <name> <value> | save | reboot | help");
    reply("names: robot_id ssid password ip gateway netmask key, and the parameters listed by show");
    reply("ok");
  } else {
    reply("error: unknown command (try help)");
  }
}

bool Console::set(const char* name, const char* value) {
  Config& config = robot_.config();
  bool ok = false;
  if (strcmp(name, "robot_id") == 0) {
    ok = parse_robot_id(value, &config.robot_id);
  } else if (strcmp(name, "ssid") == 0) {
    ok = copy_text(value, config.network.ssid, sizeof config.network.ssid);
  } else if (strcmp(name, "password") == 0) {
    ok = copy_text(value, config.network.password, sizeof config.network.password);
  } else if (strcmp(name, "ip") == 0) {
    ok = parse_ipv4(value, &config.network.ip);
  } else if (strcmp(name, "gateway") == 0) {
    ok = parse_ipv4(value, &config.network.gateway);
  } else if (strcmp(name, "netmask") == 0) {
    ok = parse_ipv4(value, &config.network.netmask);
  } else if (strcmp(name, "key") == 0) {
    uint8_t key[proto::kKeySize];
    ok = parse_hex_key(value, key);
    if (ok) {
      memcpy(config.key, key, sizeof key);
      config.has_key = true;
    }
  } else {
    for (const proto::ParamInfo& info : proto::kParams) {
      if (strcmp(name, info.name) != 0) continue;
      char* end = nullptr;
      const float number = strtof(value, &end);
      if (end == value || *end != '\0') {
        reply("error: not a number");
        return false;
      }
      if (config.set_param(static_cast<uint16_t>(info.id), number) != proto::Error::kOk) {
        reply("error: value outside the parameter's range");
        return false;
      }
      return true;
    }
    reply("error: unknown name (try help)");
    return false;
  }
  if (!ok) reply("error: invalid value");
  return ok;
}

void Console::show() {
  const Config& config = robot_.config();
  char text[96];
  char ip[16];
  snprintf(text, sizeof text, "robot_id %u", static_cast<unsigned>(config.robot_id));
  reply(text);
  snprintf(text, sizeof text, "ssid %s", config.network.ssid);
  reply(text);
  reply(config.network.password[0] != '\0' ? "password (set)" : "password (unset)");
  const struct { const char* name; uint32_t value; } addresses[] = {
      {"ip", config.network.ip}, {"gateway", config.network.gateway}, {"netmask", config.network.netmask}};
  for (const auto& address : addresses) {
    format_ipv4(address.value, ip, sizeof ip);
    snprintf(text, sizeof text, "%s %s", address.name, ip);
    reply(text);
  }
  reply(config.has_key ? "key (set)" : "key (unset)");
  snprintf(text, sizeof text, "boot_count %lu", static_cast<unsigned long>(config.boot_count));
  reply(text);
  reply(robot_.fault_flags() & proto::fault::kConfigDefaults ? "config defaults" : "config stored");
  for (size_t i = 0; i < proto::kParamCount; ++i) {
    snprintf(text, sizeof text, "%s %g", proto::kParams[i].name, static_cast<double>(config.params[i]));
    reply(text);
  }
}

}  // namespace firmware
}  // namespace floorloop
