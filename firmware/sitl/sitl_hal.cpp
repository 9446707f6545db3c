#include "sitl/sitl_hal.hpp"

#include <string.h>

namespace floorloop {
namespace firmware {
namespace sitl {

size_t SitlHal::storage_read(uint8_t* data, size_t capacity) {
  if (storage.size() > capacity) return 0;  // not a blob this firmware wrote
  memcpy(data, storage.data(), storage.size());
  return storage.size();
}

bool SitlHal::storage_write(const uint8_t* data, size_t len) {
  if (storage_fails || len == 0) return false;
  storage.assign(data, data + len);
  return true;
}

void SitlHal::send_packet(const uint8_t* data, size_t len, const PeerAddress& to) {
  if (outbox.size() == kMaxQueuedPackets) outbox.pop_front();
  outbox.push_back(Packet{std::vector<uint8_t>(data, data + len), to});
}

void SitlHal::log(const char* line) {
  if (console_lines.size() == kMaxQueuedLines) console_lines.pop_front();
  console_lines.emplace_back(line);
}

}  // namespace sitl
}  // namespace firmware
}  // namespace floorloop
