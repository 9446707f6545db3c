#include "core/config.hpp"

#include <string.h>

namespace floorloop {
namespace firmware {

namespace {

constexpr uint32_t kMagic = 0x31434C46;  // "FLC1"

// Sequential little-endian writer and reader over a fixed buffer.
struct Writer {
  uint8_t* p;
  void u8(uint8_t v) { proto::put_u8(p++, v); }
  void u16(uint16_t v) { proto::put_u16(p, v); p += 2; }
  void u32(uint32_t v) { proto::put_u32(p, v); p += 4; }
  void u64(uint64_t v) { proto::put_u64(p, v); p += 8; }
  void f32(float v) { proto::put_f32(p, v); p += 4; }
  void bytes(const void* data, size_t n) { memcpy(p, data, n); p += n; }
};

struct Reader {
  const uint8_t* p;
  uint8_t u8() { return *p++; }
  uint16_t u16() { p += 2; return proto::get_u16(p - 2); }
  uint32_t u32() { p += 4; return proto::get_u32(p - 4); }
  uint64_t u64() { p += 8; return proto::get_u64(p - 8); }
  float f32() { p += 4; return proto::get_f32(p - 4); }
  void bytes(void* data, size_t n) { memcpy(data, p, n); p += n; }
};

bool terminated(const char* text, size_t size) { return memchr(text, 0, size) != nullptr; }

}  // namespace

float Config::param(proto::ParamId id) const {
  for (size_t i = 0; i < proto::kParamCount; ++i) {
    if (proto::kParams[i].id == id) return params[i];
  }
  return 0.0f;  // unreachable for ids of the table
}

proto::Error Config::set_param(uint16_t id, float value) {
  for (size_t i = 0; i < proto::kParamCount; ++i) {
    const proto::ParamInfo& info = proto::kParams[i];
    if (static_cast<uint16_t>(info.id) != id) continue;
    if (!(value >= info.min && value <= info.max)) return proto::Error::kInvalidParamValue;  // NaN too
    params[i] = value;
    return proto::Error::kOk;
  }
  return proto::Error::kUnknownParam;
}

Config default_config() {
  Config config;
  memset(&config, 0, sizeof config);
  for (size_t i = 0; i < proto::kParamCount; ++i) config.params[i] = proto::kParams[i].default_value;
  return config;
}

size_t serialize_config(const Config& config, uint8_t* out, size_t capacity) {
  if (capacity < kConfigBlobSize) return 0;
  Writer w{out};
  w.u32(kMagic);
  w.u16(kConfigVersion);
  w.u8(config.robot_id);
  w.u8(config.has_key ? 1 : 0);
  w.bytes(config.key, sizeof config.key);
  w.bytes(config.network.ssid, sizeof config.network.ssid);
  w.bytes(config.network.password, sizeof config.network.password);
  w.u32(config.network.ip);
  w.u32(config.network.gateway);
  w.u32(config.network.netmask);
  for (float p : config.params) w.f32(p);
  w.u64(config.rx_replay_mark);
  w.u64(config.tx_counter_mark);
  w.u32(config.boot_count);
  w.u16(proto::crc16(out, static_cast<size_t>(w.p - out)));
  return static_cast<size_t>(w.p - out);
}

ConfigStatus deserialize_config(const uint8_t* data, size_t len, Config* config) {
  if (len == 0) return ConfigStatus::kMissing;
  if (len != kConfigBlobSize || proto::get_u32(data) != kMagic) return ConfigStatus::kCorrupt;
  if (proto::crc16(data, len - 2) != proto::get_u16(data + len - 2)) return ConfigStatus::kCorrupt;
  Reader r{data + 4};
  if (r.u16() != kConfigVersion) return ConfigStatus::kOtherVersion;
  Config loaded = default_config();
  loaded.robot_id = r.u8();
  loaded.has_key = r.u8() == 1;
  r.bytes(loaded.key, sizeof loaded.key);
  r.bytes(loaded.network.ssid, sizeof loaded.network.ssid);
  r.bytes(loaded.network.password, sizeof loaded.network.password);
  loaded.network.ip = r.u32();
  loaded.network.gateway = r.u32();
  loaded.network.netmask = r.u32();
  for (size_t i = 0; i < proto::kParamCount; ++i) {
    if (loaded.set_param(static_cast<uint16_t>(proto::kParams[i].id), r.f32()) != proto::Error::kOk) {
      return ConfigStatus::kCorrupt;  // a CRC-valid blob with a value out of range: not ours to trust
    }
  }
  loaded.rx_replay_mark = r.u64();
  loaded.tx_counter_mark = r.u64();
  loaded.boot_count = r.u32();
  if (!terminated(loaded.network.ssid, sizeof loaded.network.ssid) ||
      !terminated(loaded.network.password, sizeof loaded.network.password) || loaded.robot_id == 0xFF) {
    return ConfigStatus::kCorrupt;
  }
  *config = loaded;
  return ConfigStatus::kLoaded;
}

}  // namespace firmware
}  // namespace floorloop
