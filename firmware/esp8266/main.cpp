// The ESP8266 board (Wemos D1 mini / NodeMCU, Arduino core, built by PlatformIO): a thin HAL over
// the L293D, the encoders, the battery divider, EEPROM, Wi-Fi UDP and UART0. Everything that can
// be tested lives in firmware/core; this file only connects it to the pins.
//
// Not built on the CI machines (PlatformIO's registry is out of reach there); `pio run -e d1_mini`
// builds it on a machine with internet access.
#include <Arduino.h>
#include <ArduinoOTA.h>
#include <EEPROM.h>
#include <ESP8266WiFi.h>
#include <WiFiUdp.h>
#include <stdio.h>

#include "core/console.hpp"
#include "core/loop_stall_guard.hpp"
#include "core/robot.hpp"
#include "core/static_ip.hpp"
#include "core/version.hpp"
#include "esp8266/pins.hpp"
#include "floorloop/protocol/hmac_sha256.hpp"

namespace fw = floorloop::firmware;
namespace proto = floorloop::protocol;

namespace {

namespace pins = fw::esp8266_pins;
// The variant's D-labels must be the GPIOs pins.hpp assumes (d1_mini and nodemcu agree). The core's
// host mock (CORE_MOCK) numbers them 0-8, so the check is for real boards only.
#ifndef CORE_MOCK
static_assert(D0 == pins::board_gpio("D0") && D1 == pins::board_gpio("D1") && D2 == pins::board_gpio("D2") &&
                  D3 == pins::board_gpio("D3") && D4 == pins::board_gpio("D4") && D5 == pins::board_gpio("D5") &&
                  D6 == pins::board_gpio("D6") && D7 == pins::board_gpio("D7") && D8 == pins::board_gpio("D8"),
              "this board's pin labels differ from pins.hpp");
#endif

// The L293D is a slow bipolar driver: 4 kHz keeps its switching losses low and is still above
// the N20's electrical time constant. analogWrite is software PWM; 1000 steps of resolution.
// The PWM is on the inputs with the enable high: drive during the on-time, brake (both outputs
// low) during the off-time, so duty 0 brakes.
constexpr uint32_t kPwmFrequencyHz = 4000;
constexpr uint32_t kPwmRange = 1000;
// 2S LiPo through the D1 mini's 220k/100k divider and an extra 470k: 1 V at A0 is 10.1 V.
constexpr float kBatteryVoltsPerAdcVolt = 10.1f;
constexpr uint32_t kBatteryReadIntervalUs = 20000;  // analogRead too often starves Wi-Fi
constexpr size_t kEepromSize = 512;                 // one sector copy in RAM; blob + 2-byte length
constexpr uint16_t kUdpPort = 47800;
// The loop-stall check (docs/esp8266-watchdog.md): the motor enable drops when loop() has not
// run for kLoopStallBoundS, checked every kLoopStallCheckS by a timer0 (CCOMPARE0) interrupt,
// which no part of the core uses; timer1 belongs to analogWrite.
constexpr float kLoopStallBoundS = 0.1f;
constexpr float kLoopStallCheckS = 0.01f;

// The version record (core/version.hpp) in flash, where `floorloop flash` and the OTA rollout read an
// image's version without running it. `used`: nothing references it.
__attribute__((used)) const fw::VersionRecord kVersionRecord PROGMEM = {
    {'F', 'L', 'F', 'W', 'V', 'E', 'R', '1'}, fw::kFirmwareMajor, fw::kFirmwareMinor, fw::kFirmwarePatch, 0, "esp8266"};
// The Arduino core's OTA (espota) on its port 8266. Its password is derived from the robot's key
// (protocol/espota.py): 32 hex digits of HMAC-SHA256(key, "floorloop ota"); a robot without a key
// serves no OTA. The core answers the invitation and checks the password in its UDP callback, but
// runs the update (its "OK", the transfer) in ArduinoOTA.handle(), which is not called while the
// wheels turn: the host hears nothing after its authentication and reports the robot as moving.
constexpr float kOtaStillRadS = 0.05f;
bool g_ota_started = false;

// Quadrature decoding in the interrupts: both channels on CHANGE, 4 counts per encoder cycle.
volatile int32_t g_left_count = 0;
volatile int32_t g_right_count = 0;
volatile uint8_t g_left_state = 0;
volatile uint8_t g_right_state = 0;
// Index: previous AB << 2 | current AB. Invalid transitions (both bits changed) count 0.
constexpr int8_t kQuadratureStep[16] = {0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0};

IRAM_ATTR void on_left_encoder() {
  const uint8_t ab = static_cast<uint8_t>((digitalRead(pins::kLeftEncoderA) << 1) | digitalRead(pins::kLeftEncoderB));
  g_left_count += kQuadratureStep[(g_left_state << 2) | ab];
  g_left_state = ab;
}

IRAM_ATTR void on_right_encoder() {
  const uint8_t ab = static_cast<uint8_t>((digitalRead(pins::kRightEncoderA) << 1) | digitalRead(pins::kRightEncoderB));
  // The right motor is mounted mirrored: forward turns it the other way.
  g_right_count -= kQuadratureStep[(g_right_state << 2) | ab];
  g_right_state = ab;
}

// One input PWM, the other low. The low one is written first, so both never drive at once.
void drive(uint8_t forward_pin, uint8_t reverse_pin, float duty) {
  const bool reverse = duty < 0.0f;
  const float magnitude = reverse ? -duty : duty;
  digitalWrite(reverse ? forward_pin : reverse_pin, LOW);
  analogWrite(reverse ? reverse_pin : forward_pin, static_cast<int>(magnitude * static_cast<float>(kPwmRange) + 0.5f));
}

fw::LoopStallGuard g_stall_guard(0);  // bound set in setup(), once the CPU clock is known
uint32_t g_stall_check_cycles = 0;

// timer0 interrupt (in IRAM, so it runs even while the flash cache is off): drops the L293D's
// enable while the loop is stalled. digitalWrite is IRAM and interrupt-safe in the core.
IRAM_ATTR void on_stall_check() {
  const uint32_t now = ESP.getCycleCount();
  if (g_stall_guard.must_cut(now)) digitalWrite(pins::kMotorEnable, LOW);
  timer0_write(now + g_stall_check_cycles);
}

class Esp8266Hal final : public fw::Hal {
 public:
  uint64_t now_us() override { return micros64(); }

  void set_motor_duty(float left, float right) override {
    drive(pins::kLeftForward, pins::kLeftReverse, left);
    drive(pins::kRightForward, pins::kRightReverse, right);
  }

  // All four inputs low with the enable high: both outputs of each channel low, a short brake.
  void brake_motors() override {
    for (uint8_t pin : {pins::kLeftForward, pins::kLeftReverse, pins::kRightForward, pins::kRightReverse}) {
      digitalWrite(pin, LOW);
    }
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

// The stored static address, or DHCP when there is none or it is refused. A refusal shows on the
// console and as fault STATIC_IP_REJECTED; on DHCP the robot still answers DISCOVER broadcasts.
bool configure_static_ip(const fw::NetworkConfig& network) {
  char line[128];
  const fw::StaticIpError error = fw::check_static_ip(network.ip, network.gateway, network.netmask);
  if (error != fw::StaticIpError::kNone) {
    snprintf(line, sizeof line, "wifi: static IP refused (%s), using DHCP", fw::describe(error));
    g_hal.log(line);
    return false;
  }
  // ESP argument order (ip, gateway, netmask): the core reads it so because the netmask starts
  // with 255, which check_static_ip guarantees.
  if (!WiFi.config(to_ip(network.ip), to_ip(network.gateway), to_ip(network.netmask))) {
    g_hal.log("wifi: WiFi.config refused the static IP, using DHCP");
    WiFi.config(INADDR_ANY, INADDR_ANY, INADDR_ANY);  // it may have stopped the DHCP client already
    return false;
  }
  return true;
}

void start_wifi(const fw::NetworkConfig& network) {
  WiFi.persistent(false);  // our config is in EEPROM; do not wear the SDK's flash sector
  WiFi.mode(WIFI_STA);
  WiFi.setSleepMode(WIFI_NONE_SLEEP);  // modem sleep adds up to 100 ms of latency
  WiFi.setAutoReconnect(true);         // the core stops the motors while the link is down
  const bool rejected = network.ip != 0 && !configure_static_ip(network);
  g_robot.set_board_fault(proto::fault::kStaticIpRejected, rejected);
  if (network.ssid[0] != '\0') WiFi.begin(network.ssid, network.password);
}

void start_ota(const fw::Config& config) {
  if (!config.has_key) return;
  static const char kLabel[] = "floorloop ota";
  proto::HmacSha256 mac;
  mac.init(config.key, sizeof config.key);
  mac.update(reinterpret_cast<const uint8_t*>(kLabel), sizeof kLabel - 1);
  uint8_t digest[proto::kSha256DigestSize];
  mac.finish(digest);
  char password[33];
  for (size_t i = 0; i < 16; ++i) snprintf(password + 2 * i, 3, "%02x", digest[i]);
  ArduinoOTA.setPort(8266);
  ArduinoOTA.setPassword(password);
  ArduinoOTA.onStart([] {
    digitalWrite(pins::kMotorEnable, LOW);  // the update blocks the loop: the motors stay off through it
    g_hal.log("ota: update started");
  });
  ArduinoOTA.onError([](ota_error_t error) {
    char line[48];
    snprintf(line, sizeof line, "ota: update failed (error %u)", static_cast<unsigned>(error));
    g_hal.log(line);
    // The core's _runUpdate() closed every WiFiUDP (WiFiUDP::stopAll()), the robot protocol's too:
    // open it again, or a failed update (or a stale one, run after the host gave up) leaves it deaf.
    g_hal.udp().begin(kUdpPort);
    digitalWrite(pins::kMotorEnable, HIGH);
  });
  ArduinoOTA.begin(false);  // no mDNS responder: the cell file has every robot's address
  g_ota_started = true;
}

bool wheels_turning() {
  const fw::WheelSpeeds measured = g_robot.measured();
  const fw::WheelSpeeds duty = g_robot.duty();
  return fabsf(measured.left_rad_s) > kOtaStillRadS || fabsf(measured.right_rad_s) > kOtaStillRadS ||
         duty.left_rad_s != 0.0f || duty.right_rad_s != 0.0f;  // WheelSpeeds holding duties
}

void start_stall_check() {
  const uint32_t cycles_per_s = ESP.getCpuFreqMHz() * 1000000u;
  g_stall_check_cycles = static_cast<uint32_t>(kLoopStallCheckS * static_cast<float>(cycles_per_s));
  g_stall_guard.set_bound_ticks(static_cast<uint32_t>(kLoopStallBoundS * static_cast<float>(cycles_per_s)));
  g_stall_guard.loop_alive(ESP.getCycleCount());
  noInterrupts();
  timer0_isr_init();
  timer0_attachInterrupt(on_stall_check);
  timer0_write(ESP.getCycleCount() + g_stall_check_cycles);
  interrupts();
}

// Raises the enable again once the loop runs after a stall (the step before has set new duties).
uint32_t g_stalls_reported = 0;
void recover_from_stall() {
  const uint32_t stalls = g_stall_guard.stall_count();
  if (stalls == g_stalls_reported) return;
  g_stalls_reported = stalls;
  char line[96];
  snprintf(line, sizeof line, "loop: stalled over %u ms, motors were cut (%u stalls since boot)",
           static_cast<unsigned>(kLoopStallBoundS * 1000.0f), static_cast<unsigned>(stalls));
  g_hal.log(line);
  digitalWrite(pins::kMotorEnable, HIGH);
}

}  // namespace

void setup() {
  Serial.begin(115200);
  // The enable first: it is low from reset (pulled down), and stays low until the inputs are set.
  pinMode(pins::kMotorEnable, OUTPUT);
  digitalWrite(pins::kMotorEnable, LOW);
  for (uint8_t pin : {pins::kLeftForward, pins::kLeftReverse, pins::kRightForward, pins::kRightReverse}) {
    pinMode(pin, OUTPUT);
    digitalWrite(pin, LOW);
  }
  analogWriteRange(kPwmRange);
  analogWriteFreq(kPwmFrequencyHz);
  for (uint8_t pin : {pins::kLeftEncoderA, pins::kLeftEncoderB, pins::kRightEncoderA, pins::kRightEncoderB}) {
    pinMode(pin, INPUT_PULLUP);
  }
  attachInterrupt(digitalPinToInterrupt(pins::kLeftEncoderA), on_left_encoder, CHANGE);
  attachInterrupt(digitalPinToInterrupt(pins::kLeftEncoderB), on_left_encoder, CHANGE);
  attachInterrupt(digitalPinToInterrupt(pins::kRightEncoderA), on_right_encoder, CHANGE);
  attachInterrupt(digitalPinToInterrupt(pins::kRightEncoderB), on_right_encoder, CHANGE);
  EEPROM.begin(kEepromSize);
  g_robot.boot();
  start_wifi(g_robot.config().network);
  g_hal.udp().begin(kUdpPort);
  start_ota(g_robot.config());
  // No ESP.wdtEnable(timeout): the core ignores the timeout. The SDK's soft watchdog (about 3.2 s,
  // fed each time loop() returns) and the hardware one (about 8 s) stay as they are; the stall
  // check below is what bounds how long the motors run on a hung loop.
  start_stall_check();
  digitalWrite(pins::kMotorEnable, HIGH);
}

void loop() {
  g_stall_guard.loop_alive(ESP.getCycleCount());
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
  if (g_ota_started && !wheels_turning()) ArduinoOTA.handle();
  recover_from_stall();
  if (g_console.reboot_requested()) {
    digitalWrite(pins::kMotorEnable, LOW);  // motors off through the restart
    Serial.flush();
    ESP.restart();
  }
  yield();  // Wi-Fi and TCP/IP run between loop() calls (returning from loop() feeds the soft watchdog)
}
