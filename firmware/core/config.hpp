// The robot's persistent configuration: identity, key, network, parameters and the replay marks,
// stored as a versioned blob with a CRC (layout in config.cpp). A missing or corrupt blob gives
// safe defaults, and the robot says so in its telemetry (fault CONFIG_DEFAULTS).
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "floorloop/protocol/codec.hpp"

namespace floorloop {
namespace firmware {

namespace proto = floorloop::protocol;

constexpr uint16_t kConfigVersion = 1;
constexpr size_t kSsidMax = 32;
constexpr size_t kPasswordMax = 64;

struct NetworkConfig {
  char ssid[kSsidMax + 1];
  char password[kPasswordMax + 1];
  uint32_t ip;  // static address, host byte order (192.168.1.50 = 0xC0A80132)
  uint32_t gateway;
  uint32_t netmask;
};

struct Config {
  uint8_t robot_id;
  bool has_key;
  uint8_t key[proto::kKeySize];
  NetworkConfig network;
  float params[proto::kParamCount];  // in the order of proto::kParams
  // Freshness marks that survive a reboot (SPEC.md 4): no received timestamp at or below
  // rx_replay_mark is ever accepted, and the robot's own signed frames continue above tx_counter_mark.
  uint64_t rx_replay_mark;
  uint64_t tx_counter_mark;
  uint32_t boot_count;

  float param(proto::ParamId id) const;
  // Sets a parameter when the id exists and the value is within its range.
  proto::Error set_param(uint16_t id, float value);
};

Config default_config();

constexpr size_t kConfigBlobSize = 4 + 2 + 1 + 1 + proto::kKeySize + (kSsidMax + 1) + (kPasswordMax + 1) +
                                   3 * 4 + 4 * proto::kParamCount + 8 + 8 + 4 + 2;

enum class ConfigStatus : uint8_t { kLoaded, kMissing, kCorrupt, kOtherVersion };

// Writes the blob; returns its size (kConfigBlobSize), or 0 when capacity is too small.
size_t serialize_config(const Config& config, uint8_t* out, size_t capacity);
// Reads a blob; on anything but kLoaded, *config is left as it was.
ConfigStatus deserialize_config(const uint8_t* data, size_t len, Config* config);

}  // namespace firmware
}  // namespace floorloop
