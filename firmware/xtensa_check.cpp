// The firmware core as the ESP8266 holds it, for the cross-compile check (make cross-size): one
// Robot and its Console as statics on a HAL whose calls go to the board (extern "C", not linked
// here), so the sizes printed are the core's flash and static RAM on the chip.
#include "core/console.hpp"
#include "core/robot.hpp"

namespace fw = floorloop::firmware;

extern "C" {
uint64_t board_now_us();
void board_set_motor_duty(float left, float right);
void board_read_encoders(int32_t* left, int32_t* right);
float board_battery_v();
size_t board_storage_read(uint8_t* data, size_t capacity);
bool board_storage_write(const uint8_t* data, size_t len);
void board_send_packet(const uint8_t* data, size_t len, uint32_t ip, uint16_t port);
void board_log(const char* line);
}

namespace {

class BoardHal final : public fw::Hal {
 public:
  constexpr BoardHal() = default;
  uint64_t now_us() override { return board_now_us(); }
  void set_motor_duty(float left, float right) override { board_set_motor_duty(left, right); }
  void read_encoders(int32_t* left, int32_t* right) override { board_read_encoders(left, right); }
  float battery_v() override { return board_battery_v(); }
  int8_t rssi_dbm() override { return -60; }
  bool link_up() override { return true; }
  size_t storage_read(uint8_t* data, size_t capacity) override { return board_storage_read(data, capacity); }
  bool storage_write(const uint8_t* data, size_t len) override { return board_storage_write(data, len); }
  void send_packet(const uint8_t* data, size_t len, const fw::PeerAddress& to) override {
    board_send_packet(data, len, to.ip, to.port);
  }
  void log(const char* line) override { board_log(line); }
};

BoardHal g_hal;
fw::Robot g_robot(g_hal);
fw::Console g_console(g_robot, g_hal);

}  // namespace

extern "C" {
void fl_setup() { g_robot.boot(); }

void fl_loop(const uint8_t* datagram, size_t len, uint32_t ip, uint16_t port, const uint8_t* serial, size_t n) {
  if (len > 0) g_robot.handle_packet(datagram, len, fw::PeerAddress{ip, port});
  g_console.feed(serial, n);
  g_robot.step();
}
}
