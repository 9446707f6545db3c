// The ESP8266 board (Wemos D1 mini / NodeMCU, Arduino core, built by PlatformIO): a thin HAL over
// the L293D, the encoders, the battery divider, EEPROM, Wi-Fi UDP and UART0. Everything that can
// be tested lives in firmware/core; this file only connects it to the pins.
//
// Not built on the CI machines (PlatformIO's registry is out of reach there); `pio run -e d1_mini`
// builds it on a machine with internet access.
#include <Arduino.h>
#include <EEPROM.h>
#include <ESP8266WiFi.h>
#include <WiFiUdp.h>

#include "core/console.hpp"
#include "core/robot.hpp"

namespace fw = floorloop::firmware;
namespace proto = floorloop::protocol;

namespace {

// Wiring (D1 mini pin names): L293D enables take PWM, inputs set the direction.
constexpr uint8_t kLeftPwmPin = D1;
constexpr uint8_t kLeftDirPin = D2;
constexpr uint8_t kRightPwmPin = D6;
constexpr uint8_t kRightDirPin = D0;  // GPIO16 has no interrupt, so it drives a direction input
constexpr uint8_t kLeftEncoderA = D5;
constexpr uint8_t kLeftEncoderB = D7;
constexpr uint8_t kRightEncoderA = D3;
constexpr uint8_t kRightEncoderB = D4;

// The L293D is a slow bipolar driver: 4 kHz keeps its switching losses low and is still above
// the N20's electrical time constant. analogWrite is software PWM; 1000 steps of resolution.
constexpr uint32_t kPwmFrequencyHz = 4000;
constexpr uint32_t kPwmRange = 1000;
// 2S LiPo through the D1 mini's 220k/100k divider and an extra 470k: 1 V at A0 is 10.1 V.
constexpr float kBatteryVoltsPerAdcVolt = 10.1f;
constexpr uint32_t kBatteryReadIntervalUs = 20000;  // analogRead too often starves Wi-Fi
constexpr size_t kEepromSize = 512;                 // one sector copy in RAM; blob + 2-byte length
constexpr uint16_t kUdpPort = 47800;

// Quadrature decoding in the interrupts: both channels on CHANGE, 4 counts per encoder cycle.
volatile int32_t g_left_count = 0;
volatile int32_t g_right_count = 0;
volatile uint8_t g_left_state = 0;
volatile uint8_t g_right_state = 0;
// Index: previous AB << 2 | current AB. Invalid transitions (both bits changed) count 0.
constexpr int8_t kQuadratureStep[16] = {0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0};

IRAM_ATTR void on_left_encoder() {
  const uint8_t ab = static_cast<uint8_t>((digitalRead(kLeftEncoderA) << 1) | digitalRead(kLeftEncoderB));
  g_left_count += kQuadratureStep[(g_left_state << 2) | ab];
  g_left_state = ab;
}

IRAM_ATTR void on_right_encoder() {
  const uint8_t ab = static_cast<uint8_t>((digitalRead(kRightEncoderA) << 1) | digitalRead(kRightEncoderB));
  // The right motor is mounted mirrored: forward turns it the other way.
  g_right_count -= kQuadratureStep[(g_right_state << 2) | ab];
  g_right_state = ab;
}

void drive(uint8_t pwm_pin, uint8_t dir_pin, float duty) {
  const float magnitude = duty < 0.0f ? -duty : duty;
  digitalWrite(dir_pin, duty < 0.0f ? LOW : HIGH);
  analogWrite(pwm_pin, static_cast<int>(magnitude * static_cast<float>(kPwmRange) + 0.5f));
}

class Esp8266Hal final : public fw::Hal {
 public:
  uint64_t now_us() override { return micros64(); }

  void set_motor_duty(float left, float right) override {
    drive(kLeftPwmPin, kLeftDirPin, left);
    drive(kRightPwmPin, kRightDirPin, right);
  }

  void read_encoders(int32_t* left, int32_t* right) override {
    noInterrupts();  // a consistent pair, and no torn 32-bit reads
    *left = g_left_count;
    *right = g_right_count;
    interrupts();
  }

  float battery_v() override {
    const uint64_t now = micros64();
    if (now - battery_read_us_ >= kBatteryReadIntervalUs) {
      battery_v_ = static_cast<float>(analogRead(A0)) / 1023.0f * kBatteryVoltsPerAdcVolt;
      battery_read_us_ = now;
    }
    return battery_v_;
  }

  int8_t rssi_dbm() override { return link_up() ? static_cast<int8_t>(WiFi.RSSI()) : 0; }
  bool link_up() override { return WiFi.status() == WL_CONNECTED; }

  size_t storage_read(uint8_t* data, size_t capacity) override {
    const size_t len = static_cast<size_t>(EEPROM.read(0) | (EEPROM.read(1) << 8));
    if (len == 0xFFFF || len == 0 || len > capacity || len + 2 > kEepromSize) return 0;  // erased flash
    for (size_t i = 0; i < len; ++i) data[i] = EEPROM.read(static_cast<int>(i + 2));
    return len;
  }

  bool storage_write(const uint8_t* data, size_t len) override {
    if (len + 2 > kEepromSize) return false;
    EEPROM.write(0, static_cast<uint8_t>(len));
    EEPROM.write(1, static_cast<uint8_t>(len >> 8));
    for (size_t i = 0; i < len; ++i) EEPROM.write(static_cast<int>(i + 2), data[i]);
    return EEPROM.commit();
  }

  void send_packet(const uint8_t* data, size_t len, const fw::PeerAddress& to) override {
    udp_.beginPacket(IPAddress(static_cast<uint8_t>(to.ip >> 24), static_cast<uint8_t>(to.ip >> 16),
                               static_cast<uint8_t>(to.ip >> 8), static_cast<uint8_t>(to.ip)),
                     to.port);
    udp_.write(data, len);
    udp_.endPacket();
  }

  void log(const char* line) override { Serial.println(line); }

  WiFiUDP& udp() { return udp_; }

 private:
  WiFiUDP udp_;
  float battery_v_ = 0.0f;
  uint64_t battery_read_us_ = 0;
};

Esp8266Hal g_hal;
fw::Robot g_robot(g_hal);
fw::Console g_console(g_robot, g_hal);

IPAddress to_ip(uint32_t ip) {
  return IPAddress(static_cast<uint8_t>(ip >> 24), static_cast<uint8_t>(ip >> 16), static_cast<uint8_t>(ip >> 8),
                   static_cast<uint8_t>(ip));
}

void start_wifi(const fw::NetworkConfig& network) {
  WiFi.persistent(false);  // our config is in EEPROM; do not wear the SDK's flash sector
  WiFi.mode(WIFI_STA);
  WiFi.setSleepMode(WIFI_NONE_SLEEP);  // modem sleep adds up to 100 ms of latency
  WiFi.setAutoReconnect(true);         // the core stops the motors while the link is down
  if (network.ip != 0) WiFi.config(to_ip(network.ip), to_ip(network.gateway), to_ip(network.netmask));
  if (network.ssid[0] != '\0') WiFi.begin(network.ssid, network.password);
}

}  // namespace

void setup() {
  Serial.begin(115200);
  for (uint8_t pin : {kLeftPwmPin, kLeftDirPin, kRightPwmPin, kRightDirPin}) {
    pinMode(pin, OUTPUT);
    digitalWrite(pin, LOW);
  }
  analogWriteRange(kPwmRange);
  analogWriteFreq(kPwmFrequencyHz);
  for (uint8_t pin : {kLeftEncoderA, kLeftEncoderB, kRightEncoderA, kRightEncoderB}) pinMode(pin, INPUT_PULLUP);
  attachInterrupt(digitalPinToInterrupt(kLeftEncoderA), on_left_encoder, CHANGE);
  attachInterrupt(digitalPinToInterrupt(kLeftEncoderB), on_left_encoder, CHANGE);
  attachInterrupt(digitalPinToInterrupt(kRightEncoderA), on_right_encoder, CHANGE);
  attachInterrupt(digitalPinToInterrupt(kRightEncoderB), on_right_encoder, CHANGE);
  EEPROM.begin(kEepromSize);
  g_robot.boot();
  start_wifi(g_robot.config().network);
  g_hal.udp().begin(kUdpPort);
  ESP.wdtEnable(WDTO_1S);
}

void loop() {
  uint8_t datagram[proto::kMaxFrameSize + 1];  // one byte more, so an over-long datagram shows
  while (g_hal.udp().parsePacket() > 0) {
    const int n = g_hal.udp().read(datagram, sizeof datagram);
    const uint32_t ip = g_hal.udp().remoteIP();  // lwIP order: first octet in the low byte
    const uint32_t host_order = ((ip & 0xFF) << 24) | ((ip & 0xFF00) << 8) | ((ip >> 8) & 0xFF00) | (ip >> 24);
    if (n > 0) g_robot.handle_packet(datagram, static_cast<size_t>(n), fw::PeerAddress{host_order, g_hal.udp().remotePort()});
  }
  uint8_t console_bytes[64];
  const size_t available = static_cast<size_t>(Serial.available());
  if (available > 0) {
    const size_t n = Serial.readBytes(console_bytes, available < sizeof console_bytes ? available : sizeof console_bytes);
    g_console.feed(console_bytes, n);
  }
  g_robot.step();
  if (g_console.reboot_requested()) {
    Serial.flush();
    ESP.restart();
  }
  ESP.wdtFeed();
  yield();  // Wi-Fi and TCP/IP run between loop() calls
}
