// Stateful libFuzzer target on the firmware core (make fuzz-build): one provisioned Robot on a
// SITL-style HAL without heap (fixed buffers, the SITL motor model on both wheels), no network.
//
// The input is a sequence of 16-byte steps (kStep): a frame (message of the table, fields, flags,
// link, timestamp step; signed with the robot's key, so it reaches the handlers), a time gap during
// which the board steps the robot every 2 ms, a reboot, storage writes failing or not, the battery,
// the link, or a replay of an earlier frame. After every step the harness checks:
//   - failsafe: once the bound of SPEC.md 8 has passed since the last motion command the robot acted
//     on (failsafe_timeout_s, the stop ramp at failsafe_decel_rad_s2 from the fastest setpoint
//     allowed, and a second for the brake), the duties are 0 and the wheels stand;
//   - no duty while an ESTOP is latched;
//   - no frame acted on twice, across reboots (a hash set of acted frames);
//   - the stored replay mark is at or above every timestamp accepted for this robot while flash works;
//   - a frame whose mark could not be stored is not acted on: at most a NACK(STORAGE_FAILED) answers it;
//   - every frame the robot sends verifies under its key, fresh on one host-side window kept across
//     the robot's reboots (its transmit counter never repeats);
//   - no heap use inside the robot (a sanitizer malloc hook), and ASan/UBSan clean.
// A frame is "acted on" when the robot's freshness state accepted it, it was addressed to this
// robot, and the stored mark covers its timestamp (SPEC.md 4: a robot acts only after that write).

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include <new>

#include "core/config.hpp"
#include "core/robot.hpp"
#include "floorloop/protocol/codec.hpp"
#include "sitl/motor_model.hpp"
#include "frame_mutator.hpp"  // protocol/fuzz

namespace fw = floorloop::firmware;
namespace fp = floorloop::protocol;
namespace fz = floorloop::fuzz;

// Counts allocations while the robot runs (the ASan and libFuzzer builds provide the hook).
extern "C" int __sanitizer_install_malloc_and_free_hooks(void (*)(const volatile void*, size_t),
                                                         void (*)(const volatile void*)) __attribute__((weak));

namespace {

constexpr uint8_t kRobotId = 3;
constexpr size_t kStep = 16;
constexpr uint64_t kStepUs = 2000;  // a frame's own delay unit
constexpr fw::PeerAddress kHost{0x7F000001, 40000};
constexpr size_t kReplayRing = 16;
constexpr size_t kActedSlots = 1024;  // > the most frames one input can carry

// Per thread: the hook also sees libFuzzer's own threads (its RSS monitor), whose allocations while
// the robot runs are not the robot's.
thread_local bool g_in_robot = false;
size_t g_robot_allocations = 0;

void on_malloc(const volatile void*, size_t) {
  if (g_in_robot) ++g_robot_allocations;
}
void on_free(const volatile void*) {}

void require(bool ok) {
  if (!ok) __builtin_trap();
}

// The HAL: the SITL board's behaviour on fixed buffers, and what the robot sends checked at once.
class FuzzHal final : public fw::Hal {
 public:
  uint64_t now_us() override { return now; }
  void set_motor_duty(float l, float r) override {
    left = l;
    right = r;
    brake = false;
  }
  void brake_motors() override {
    left = right = 0.0f;
    brake = true;
  }
  void read_encoders(int32_t* l, int32_t* r) override {
    *l = motors[0].encoder_count();
    *r = motors[1].encoder_count();
  }
  float battery_v() override { return battery; }
  int8_t rssi_dbm() override { return -55; }
  bool link_up() override { return link; }
  size_t storage_read(uint8_t* data, size_t capacity) override {
    if (stored > capacity) return 0;
    memcpy(data, storage, stored);
    return stored;
  }
  bool storage_write(const uint8_t* data, size_t len) override {
    if (storage_fails || len == 0 || len > sizeof storage) return false;
    memcpy(storage, data, len);
    stored = len;
    return true;
  }
  void send_packet(const uint8_t* data, size_t len, const fw::PeerAddress&) override;
  void log(const char*) override {}

  void physics(float dt_s) {
    motors[0].step(left, dt_s, brake);
    motors[1].step(right, dt_s, brake);
  }

  uint64_t now = 1;
  float left = 0.0f, right = 0.0f;
  bool brake = false;
  float battery = 7.4f;
  bool link = true;
  bool storage_fails = false;
  uint8_t storage[512] = {};
  size_t stored = 0;
  fw::sitl::MotorModel motors[2];
  // What the host sees of the robot's frames: one freshness state for the robot's stream.
  fp::ReplayWindow host_window;
  uint8_t last_reply_msg = 0;   // msg_id of the robot's last frame
  uint8_t last_reply_about = 0;  // the msg_id an ACK/NACK answers
  uint8_t last_nack_reason = 0;
};

void FuzzHal::send_packet(const uint8_t* data, size_t len, const fw::PeerAddress&) {
  fp::FrameView view;
  const fp::Error error = fp::decode_frame(data, len, &fz::test_key(), &host_window, &view);
  // Unsigned answers (an unsigned DISCOVER's IDENTITY, an unsigned PING's PONG) have no freshness.
  require(error == fp::Error::kOk);
  require(view.robot_id == kRobotId);
  last_reply_msg = view.msg_id;
  last_reply_about = view.payload_len > 0 ? view.payload[0] : 0;
  last_nack_reason = view.msg_id == fp::Nack::kId ? view.payload[3] : 0;
}

struct Sent {
  uint8_t bytes[fp::kMaxFrameSize];
  size_t len;
};

struct Harness {
  FuzzHal hal;
  alignas(fw::Robot) unsigned char robot_storage[sizeof(fw::Robot)];
  fw::Robot* robot = nullptr;
  uint64_t timestamp = 1000;
  uint16_t seq = 0;
  // Failsafe bookkeeping since the last motion command acted on (or the last reboot).
  uint64_t motion_at_us = 0;
  float worst_timeout_s = 0.0f, fastest_rad_s = 0.0f, slowest_decel = 1000.0f;
  bool estop = false;
  Sent ring[kReplayRing];
  size_t ring_count = 0;
  uint64_t acted[kActedSlots];
  size_t acted_count = 0;

  float param(fp::ParamId id) const { return robot->config().param(id); }

  void call_boot() {
    if (robot != nullptr) robot->~Robot();
    robot = new (robot_storage) fw::Robot(hal);
    g_in_robot = true;
    robot->boot();
    g_in_robot = false;
    estop = false;
    motion_at_us = hal.now;  // the wheels may still turn: they coast
    worst_timeout_s = 0.0f;
    fastest_rad_s = 0.0f;
    slowest_decel = 1000.0f;
  }

  void reset() {
    if (robot != nullptr) robot->~Robot();
    hal.~FuzzHal();
    new (&hal) FuzzHal();
    fw::Config config = fw::default_config();
    config.robot_id = kRobotId;
    config.has_key = true;
    for (size_t i = 0; i < fp::kKeySize; ++i) config.key[i] = static_cast<uint8_t>(i);
    hal.stored = fw::serialize_config(config, hal.storage, sizeof hal.storage);
    timestamp = 1000;
    seq = 0;
    ring_count = 0;
    acted_count = 0;
    robot = nullptr;
    call_boot();
  }

  void track_params() {
    worst_timeout_s = fmaxf(worst_timeout_s, param(fp::ParamId::kFailsafeTimeoutS));
    fastest_rad_s = fmaxf(fastest_rad_s, param(fp::ParamId::kMaxWheelSpeedRadS));
    slowest_decel = fminf(slowest_decel, param(fp::ParamId::kFailsafeDecelRadS2));
  }

  void advance(uint64_t us) {
    // The board steps the robot once per control period (what a faster poll would also see).
    const uint64_t period = static_cast<uint64_t>(1e6f / param(fp::ParamId::kControlRateHz));
    const uint64_t end = hal.now + us;
    while (hal.now < end) {
      const uint64_t dt = end - hal.now < period ? end - hal.now : period;
      hal.physics(static_cast<float>(dt) * 1e-6f);
      hal.now += dt;
      g_in_robot = true;
      robot->step();
      g_in_robot = false;
      check_outputs();
    }
  }

  void check_outputs() {
    if (estop) require(hal.left == 0.0f && hal.right == 0.0f);
    const float bound_s = worst_timeout_s + fastest_rad_s / slowest_decel + 1.0f;
    if (static_cast<float>(hal.now - motion_at_us) * 1e-6f > bound_s) {
      require(hal.left == 0.0f && hal.right == 0.0f);
      require(fabsf(hal.motors[0].speed_rad_s) < 0.5f && fabsf(hal.motors[1].speed_rad_s) < 0.5f);
      require(robot->state() != fp::RobotState::kDriving);
    }
  }

  static uint64_t hash(const uint8_t* data, size_t len) {
    uint64_t h = 1469598103934665603ull;  // FNV-1a
    for (size_t i = 0; i < len; ++i) h = (h ^ data[i]) * 1099511628211ull;
    return h;
  }

  // Delivers one frame and checks what it did.
  void deliver(const uint8_t* frame, size_t len) {
    fp::FrameView view;
    const fp::Error decoded = fp::decode_frame(frame, len, &fz::test_key(), nullptr, &view);
    const bool candidate = decoded == fp::Error::kOk && view.is_signed;
    const uint64_t bound_before = candidate ? robot->replay_window().bound(view.link_id) : 0;
    hal.last_reply_msg = 0;
    g_in_robot = true;
    robot->handle_packet(frame, len, kHost);
    g_in_robot = false;
    if (!candidate) return;
    const bool window_accepted =
        robot->replay_window().bound(view.link_id) == view.timestamp && bound_before < view.timestamp;
    const bool for_us = view.robot_id == kRobotId ||
                        (view.robot_id == fp::kBroadcastRobotId && view.msg_id == fp::Discover::kId);
    if (!window_accepted || !for_us) return;
    fw::Config stored = fw::default_config();
    require(fw::deserialize_config(hal.storage, hal.stored, &stored) == fw::ConfigStatus::kLoaded);
    // While flash works the mark covers every accepted timestamp.
    if (!hal.storage_fails) require(stored.rx_replay_mark >= view.timestamp);
    if (stored.rx_replay_mark < view.timestamp) {
      // Refused, not acted on: the only answer it may draw is NACK(STORAGE_FAILED) (or none, when
      // the NACK budget or the robot's own counter write ran out).
      require(hal.last_reply_msg == 0 ||
              (hal.last_reply_msg == fp::Nack::kId && hal.last_reply_about == view.msg_id &&
               hal.last_nack_reason == static_cast<uint8_t>(fp::Error::kStorageFailed)));
      return;
    }
    const uint64_t h = hash(frame, len);
    for (size_t i = 0; i < acted_count; ++i) require(acted[i] != h);  // never acted on twice
    if (acted_count < kActedSlots) acted[acted_count++] = h;
    switch (view.msg_id) {
      case fp::SetWheelSpeeds::kId:
      case fp::SetTwist::kId:
        if (!estop) {
          motion_at_us = hal.now;
          worst_timeout_s = fastest_rad_s = 0.0f;
          slowest_decel = 1000.0f;
        }
        break;
      case fp::Estop::kId:
        estop = true;
        require(hal.brake || (hal.left == 0.0f && hal.right == 0.0f));
        break;
      case fp::ClearEstop::kId:
        estop = false;
        break;
      default:
        break;
    }
  }

  // Builds a frame from a step: s[1] message, s[2] flags, s[3] link, s[4..5] timestamp step,
  // s[6..15] field material.
  size_t build(const uint8_t* s, uint8_t* out) {
    const uint8_t flags = s[2];
    const fp::MessageInfo& info = fp::kMessages[s[1] % fz::kMessageCount];
    const uint8_t* m = s + 6;
    const int32_t a = static_cast<int32_t>(fp::get_u32(m));
    const int32_t b = static_cast<int32_t>(fp::get_u32(m + 4));
    const uint16_t c = fp::get_u16(m + 8);
    const bool in_range = (flags & 0x80) == 0;
    uint8_t* payload = out + fp::kHeaderSize;
    size_t payload_len = 0;
    switch (info.id) {
      case fp::SetWheelSpeeds::kId:
      case fp::SetTwist::kId: {
        const int32_t limit = info.id == fp::SetTwist::kId ? 50000 : 100000;
        const int32_t second = info.id == fp::SetTwist::kId ? 500000 : 100000;
        fp::put_i32(payload, in_range ? a % (limit + 1) : a);
        fp::put_i32(payload + 4, in_range ? b % (second + 1) : b);
        fp::put_u16(payload + 8, in_range ? static_cast<uint16_t>(1 + c % 10000) : c);
        payload_len = 10;
        break;
      }
      case fp::SetParam::kId: {
        const uint16_t id = static_cast<uint16_t>(in_range ? 1 + m[0] % 18 : c);
        const fp::ParamInfo* p = fp::find_param(id);
        float value = 0.0f;
        if (p != nullptr && in_range) {
          value = p->min + (p->max - p->min) * static_cast<float>(fp::get_u16(m + 2)) / 65535.0f;
        } else {
          value = fp::get_f32(m + 2);
        }
        fp::put_u16(payload, id);
        fp::put_f32(payload + 2, value);
        payload[6] = in_range ? (m[6] & 1) : m[6];
        payload_len = 7;
        break;
      }
      case fp::GetParam::kId:
        fp::put_u16(payload, static_cast<uint16_t>(in_range ? m[0] % 19 : c));
        payload_len = 2;
        break;
      default:
        // Any other message (the robot-to-host ones included): the table's length, bytes from the step.
        payload_len = info.fixed_size + (info.max_size > info.fixed_size ? m[9] % (info.max_size - info.fixed_size + 1) : 0);
        for (size_t i = 0; i < payload_len; ++i) payload[i] = m[i % 10];
    }
    if (flags & 0x40) payload_len = (payload_len + 1 + (m[1] & 3)) % 12;  // a length the message may refuse
    const uint8_t robot_id = (flags & 0x04) ? fp::kBroadcastRobotId : (flags & 0x08) ? 4 : kRobotId;
    // Timestamp: mostly the next one, sometimes a step back or a repeat (replay attempts).
    const int16_t step = static_cast<int16_t>(fp::get_u16(s + 4));
    if (step > -256 || (flags & 0x20)) {
      timestamp += 1 + static_cast<uint16_t>(step) % 64;
    } else {
      timestamp = timestamp > 1u + static_cast<uint64_t>(-step) ? timestamp - static_cast<uint64_t>(-step) : 1;
    }
    if ((s[3] & 0xF0) == 0xF0) timestamp += fp::kReplayReserve;  // beyond the stored mark's reserve
    const fp::Signing signing{&fz::test_key(), static_cast<uint8_t>(1 + s[3] % 6), timestamp};
    const size_t len = fp::finish_frame(info.id, info.crc_extra, payload_len, robot_id, seq++,
                                        (flags & 0x01) ? nullptr : &signing, out);
    if (flags & 0x10) out[m[0] % len] ^= static_cast<uint8_t>(1u << (m[1] % 8));  // corrupted in transit
    return len;
  }

  void run_step(const uint8_t* s) {
    const uint8_t op = s[0] % 16;
    if (op <= 8) {
      Sent& sent = ring[ring_count % kReplayRing];
      sent.len = build(s, sent.bytes);
      ++ring_count;
      deliver(sent.bytes, sent.len);
      track_params();
      advance(kStepUs * (s[2] >> 6));
    } else if (op <= 10) {
      const uint64_t ms = 1 + s[6] * ((s[7] & 3) == 0 ? 20u : 2u);
      advance(ms * 1000);
    } else if (op == 11) {
      call_boot();
    } else if (op == 12) {
      hal.storage_fails = (s[1] & 1) != 0;
    } else if (op == 13) {
      hal.battery = static_cast<float>(s[1]) * 0.04f;  // 0-10.2 V around the 6.4 V cut-off
    } else if (op == 14) {
      hal.link = (s[1] & 1) == 0;
    } else if (ring_count > 0) {
      const size_t back = s[1] % (ring_count < kReplayRing ? ring_count : kReplayRing);
      const Sent& old = ring[(ring_count - 1 - back) % kReplayRing];
      Sent copy = old;
      deliver(copy.bytes, copy.len);
    }
    track_params();
    check_outputs();
  }
};

Harness* harness() {
  static Harness* h = [] {
    if (__sanitizer_install_malloc_and_free_hooks != nullptr) {
      __sanitizer_install_malloc_and_free_hooks(on_malloc, on_free);
    }
    static Harness instance;
    return &instance;
  }();
  return h;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  Harness* h = harness();
  h->reset();
  g_robot_allocations = 0;
  for (size_t at = 0; at + kStep <= size; at += kStep) h->run_step(data + at);
  // Then the board runs on alone until the failsafe bound has passed: the robot must have stopped.
  const float left_s = h->worst_timeout_s + h->fastest_rad_s / h->slowest_decel + 1.0f -
                       static_cast<float>(h->hal.now - h->motion_at_us) * 1e-6f;
  if (left_s > 0.0f && left_s < 10.0f) h->advance(static_cast<uint64_t>(left_s * 1e6f) + 20000);
  require(g_robot_allocations == 0);
  return 0;
}

extern "C" size_t LLVMFuzzerMutate(uint8_t* data, size_t size, size_t max_size);

// Step-aware mutations: insert, duplicate, delete or swap whole steps, or change one step's
// operation, message, flags, timestamp step or fields; otherwise libFuzzer's byte mutations.
extern "C" size_t LLVMFuzzerCustomMutator(uint8_t* data, size_t size, size_t max_size, unsigned int seed) {
  fz::Rng rng{seed | 1u};
  size -= size % kStep;
  const size_t steps = size / kStep;
  const size_t capacity = max_size / kStep;
  const uint32_t choice = rng.next() % 8;
  if (choice == 0 || steps == 0) {
    if (steps < capacity) {  // insert a fresh step at a random place
      const size_t at = steps == 0 ? 0 : rng.next() % (steps + 1);
      memmove(data + (at + 1) * kStep, data + at * kStep, (steps - at) * kStep);
      for (size_t i = 0; i < kStep; ++i) data[at * kStep + i] = static_cast<uint8_t>(rng.next());
      data[at * kStep] = static_cast<uint8_t>(rng.next() % 9);  // mostly frames
      return size + kStep;
    }
  } else if (choice == 1 && steps < capacity) {  // duplicate a step (a repeated frame)
    const size_t from = rng.next() % steps;
    memmove(data + (from + 1) * kStep, data + from * kStep, (steps - from) * kStep);
    return size + kStep;
  } else if (choice == 2 && steps > 1) {  // delete a step
    const size_t at = rng.next() % steps;
    memmove(data + at * kStep, data + (at + 1) * kStep, (steps - at - 1) * kStep);
    return size - kStep;
  } else if (choice == 3 && steps > 1) {  // swap two steps
    uint8_t tmp[kStep];
    uint8_t* x = data + (rng.next() % steps) * kStep;
    uint8_t* y = data + (rng.next() % steps) * kStep;
    memcpy(tmp, x, kStep);
    memmove(x, y, kStep);
    memcpy(y, tmp, kStep);
    return size;
  } else if (choice <= 6) {  // one field of one step
    uint8_t* s = data + (rng.next() % steps) * kStep;
    switch (rng.next() % 6) {
      case 0: s[0] = static_cast<uint8_t>(rng.next()); break;
      case 1: s[1] = static_cast<uint8_t>(rng.next() % fz::kMessageCount); break;
      case 2: s[2] ^= static_cast<uint8_t>(1u << (rng.next() % 8)); break;
      case 3: fp::put_u16(s + 4, static_cast<uint16_t>(rng.chance(4) ? -(static_cast<int>(rng.next() % 2000) + 256) : rng.next() % 64)); break;
      case 4: s[6 + rng.next() % 10] = static_cast<uint8_t>(rng.next()); break;
      default: s[3] = static_cast<uint8_t>(rng.next()); break;
    }
    return size;
  }
  const size_t mutated = LLVMFuzzerMutate(data, size, max_size);
  return mutated - mutated % kStep;
}
