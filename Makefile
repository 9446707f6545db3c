# floorloop: `make demo` and `make test` work from a fresh clone on Debian 12 (see README.md).
PY := .venv/bin/python
BUILD := build
STAMP := .venv/.installed
FUZZ_SECONDS ?= 10
XTENSA_FLAGS := -std=c++17 -Os -fno-exceptions -fno-rtti -mlongcalls -ffunction-sections -fdata-sections \
                -Wall -Wextra -Werror -Iprotocol/cpp/include
FUZZ_FLAGS := -std=c++17 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined \
              -Iprotocol/cpp/include
PROTOCOL_HEADERS := $(wildcard protocol/cpp/include/floorloop/protocol/*.hpp)

.PHONY: all deps build lint test test-cpp test-python test-lx106 cross-size fuzz-build fuzz-smoke fuzz fuzz-coverage fuzz-coverage-build fuzz-compare fuzz-afl-build fuzz-live-compare demo scenarios bench clean

all: build

deps: $(STAMP)

$(STAMP): pyproject.toml tools/install-system-deps.sh
	tools/install-system-deps.sh
	python3 -m venv .venv
	$(PY) -m pip install -q -e '.[test]'
	touch $@

build: deps
	cmake -S . -B $(BUILD) -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo
	cmake --build $(BUILD)

test: lint test-cpp test-python cross-size test-lx106 fuzz-smoke

# One import style (absolute, sorted) and no unused names (ruff.toml).
lint: deps
	.venv/bin/ruff check .

test-cpp: build
	ctest --test-dir $(BUILD) --output-on-failure

test-python: build
	$(PY) -m pytest

# The firmware's control step on the ESP8266's CPU (lx106) under QEMU: bit-exact against x86-64,
# and its instructions per step.
test-lx106: deps
	python3 firmware/test/lx106/run_qemu_test.py --build-dir $(BUILD)/lx106

# The codec and the firmware core as the ESP8266 gets them: cross-compiled with Debian's lx106
# toolchain, sizes printed. On the chip .data, .bss and .rodata all live in its ~80 kB of DRAM, of
# which the SDK, lwIP and Wi-Fi need about 40 kB as heap; the core (one Robot, its Console, the
# codec) must stay within FIRMWARE_RAM_BUDGET bytes of it.
FIRMWARE_RAM_BUDGET := 8192
FIRMWARE_SOURCES := firmware/core/config.cpp firmware/core/console.cpp firmware/core/robot.cpp firmware/xtensa_check.cpp
cross-size: deps
	mkdir -p $(BUILD)/xtensa
	xtensa-lx106-elf-g++ $(XTENSA_FLAGS) -c protocol/cpp/xtensa_check.cpp -o $(BUILD)/xtensa/protocol_codec.o
	xtensa-lx106-elf-size $(BUILD)/xtensa/protocol_codec.o
	@! xtensa-lx106-elf-objdump -h $(BUILD)/xtensa/protocol_codec.o | grep -E "\.(ctors|init_array)" || (echo "global constructors in the codec" && false)
	for f in $(FIRMWARE_SOURCES); do \
	  xtensa-lx106-elf-g++ $(XTENSA_FLAGS) -ffp-contract=off -Wdouble-promotion -Ifirmware -c $$f \
	    -o $(BUILD)/xtensa/$$(basename $$f .cpp).o || exit 1; done
	xtensa-lx106-elf-g++ -r -nostdlib -o $(BUILD)/xtensa/firmware_core.o \
	  $(patsubst %.cpp,$(BUILD)/xtensa/%.o,$(notdir $(FIRMWARE_SOURCES)))
	xtensa-lx106-elf-size $(BUILD)/xtensa/firmware_core.o
	@xtensa-lx106-elf-size -A $(BUILD)/xtensa/firmware_core.o | awk '$$1 ~ /^\.(rodata|data|bss)/ { ram += $$2 } \
	  END { printf "firmware core static RAM (.data + .bss + .rodata): %d bytes, budget $(FIRMWARE_RAM_BUDGET)\n", ram; \
	  exit (ram > $(FIRMWARE_RAM_BUDGET)) }'

# The C++ fuzz targets: the decoder (protocol/fuzz/fuzz_decode.cpp) and the firmware core's command
# handler with its state (firmware/test/fuzz/fuzz_robot.cpp), each with its structure-aware mutator;
# built for libFuzzer with ASan and UBSan, for clang's source-based coverage (replaying a corpus),
# and for AFL++ (afl-clang-fast++, its libFuzzer driver, ASan and UBSan).
FUZZ_ROBOT_SOURCES := firmware/test/fuzz/fuzz_robot.cpp firmware/core/robot.cpp firmware/core/config.cpp
FUZZ_ROBOT_FLAGS := -ffp-contract=off -Ifirmware -Iprotocol/fuzz
FUZZ_DEPS := $(PROTOCOL_HEADERS) protocol/fuzz/frame_mutator.hpp
COVERAGE_FLAGS := -std=c++17 -g -O1 -fsanitize=fuzzer -fprofile-instr-generate -fcoverage-mapping -Iprotocol/cpp/include
fuzz-build: $(BUILD)/fuzz/fuzz_decode $(BUILD)/fuzz/fuzz_robot

$(BUILD)/fuzz/fuzz_decode: protocol/fuzz/fuzz_decode.cpp $(FUZZ_DEPS) | deps
	mkdir -p $(BUILD)/fuzz
	clang++ $(FUZZ_FLAGS) -Iprotocol/fuzz $< -o $@

$(BUILD)/fuzz/fuzz_robot: $(FUZZ_ROBOT_SOURCES) $(FUZZ_DEPS) $(wildcard firmware/core/*.hpp firmware/sitl/motor_model.hpp) | deps
	mkdir -p $(BUILD)/fuzz
	clang++ $(FUZZ_FLAGS) $(FUZZ_ROBOT_FLAGS) $(FUZZ_ROBOT_SOURCES) -o $@

$(BUILD)/fuzz/cov/fuzz_decode: protocol/fuzz/fuzz_decode.cpp $(FUZZ_DEPS) | deps
	mkdir -p $(BUILD)/fuzz/cov
	clang++ $(COVERAGE_FLAGS) -Iprotocol/fuzz $< -o $@

$(BUILD)/fuzz/cov/fuzz_robot: $(FUZZ_ROBOT_SOURCES) $(FUZZ_DEPS) $(wildcard firmware/core/*.hpp firmware/sitl/motor_model.hpp) | deps
	mkdir -p $(BUILD)/fuzz/cov
	clang++ $(COVERAGE_FLAGS) $(FUZZ_ROBOT_FLAGS) $(FUZZ_ROBOT_SOURCES) -o $@

$(BUILD)/fuzz/afl/fuzz_decode: protocol/fuzz/fuzz_decode.cpp $(FUZZ_DEPS) | deps
	mkdir -p $(BUILD)/fuzz/afl
	AFL_USE_ASAN=1 AFL_USE_UBSAN=1 AFL_QUIET=1 afl-clang-fast++ -std=c++17 -g -O1 -fsanitize=fuzzer \
	  -Iprotocol/cpp/include -Iprotocol/fuzz $< -o $@

$(BUILD)/fuzz/afl/fuzz_robot: $(FUZZ_ROBOT_SOURCES) $(FUZZ_DEPS) $(wildcard firmware/core/*.hpp firmware/sitl/motor_model.hpp) | deps
	mkdir -p $(BUILD)/fuzz/afl
	AFL_USE_ASAN=1 AFL_USE_UBSAN=1 AFL_QUIET=1 afl-clang-fast++ -std=c++17 -g -O1 -fsanitize=fuzzer \
	  -Iprotocol/cpp/include $(FUZZ_ROBOT_FLAGS) $(FUZZ_ROBOT_SOURCES) -o $@

fuzz-coverage-build: $(BUILD)/fuzz/cov/fuzz_decode $(BUILD)/fuzz/cov/fuzz_robot
fuzz-afl-build: $(BUILD)/fuzz/afl/fuzz_decode $(BUILD)/fuzz/afl/fuzz_robot

# A bounded smoke run of every fuzzer (make fuzz runs them longer); fails on any finding.
fuzz-smoke: build fuzz-build
	$(PY) -m floorloop.protocol.fuzz.run --seconds $(FUZZ_SECONDS)

# Every target for 300 s, then the summary table with line coverage of what the runs reached.
fuzz: build fuzz-build fuzz-coverage-build
	$(PY) -m floorloop.protocol.fuzz.run --seconds 300 --coverage

# libFuzzer on both C++ targets for FUZZ_COVERAGE_SECONDS (in parallel), then line and branch coverage
# of protocol/ and firmware/core per file (llvm-cov), and the lines never reached.
FUZZ_COVERAGE_SECONDS ?= 300
fuzz-coverage: fuzz-build fuzz-coverage-build
	$(PY) -m floorloop.protocol.fuzz.coverage --seconds $(FUZZ_COVERAGE_SECONDS)

# libFuzzer and AFL++ side by side on both C++ targets, the same budget each, one run.
FUZZ_COMPARE_SECONDS ?= 120
fuzz-compare: fuzz-build fuzz-coverage-build fuzz-afl-build
	$(PY) -m floorloop.protocol.fuzz.compare --seconds $(FUZZ_COMPARE_SECONDS)

# The live network fuzzers side by side against the SITL robot on loopback: ours (floorloop fuzz)
# and boofuzz with a protocol definition generated from messages.toml.
FUZZ_LIVE_SECONDS ?= 60
fuzz-live-compare: build
	$(PY) -m floorloop.tools.boofuzz_robot --seconds $(FUZZ_LIVE_SECONDS)

demo: build
	$(PY) -m floorloop.tools.cli demo

# The reference experiments in full (30 trials each) and the robustness scenarios, against the emulated
# cell's ground truth, on the default cell, on the reference's six-robot cell and on the wide cell of
# tilted cameras with rolling shutters (cells/tilted_three.toml); prints each result
# table and writes each recording and its plots; and the wrist camera's station localisation with 30
# trials per station and condition; and a fleet update: six robots flashed over the air, then driven
# (tests/scenario_ota_fleet.py); and laser scanning (issue 17): machine identification on 1000 held-out scans,
# the tilted scanner over every box height and distance, passing with 100 trials per planner and opponent,
# their pictures in scenarios-output/laser/.
SCENARIO_CELLS = cells/default.toml cells/reference_six.toml cells/tilted_three.toml
scenarios: build
	status=0; for cell in $(SCENARIO_CELLS); do \
	  out=scenarios-output/$$(basename $$cell .toml); mkdir -p $$out; \
	  $(PY) -m floorloop.tools.cli experiments $$cell --single 30 --multi 30 --sequential 1 --robustness \
	    --record $$out/run.jsonl --plot $$out || status=1; \
	done; \
	FLOORLOOP_STATION_TRIALS=30 $(PY) -m pytest -q -p no:cacheprovider tests/test_manipulator_vision.py || status=1; \
	$(PY) -m pytest -q -p no:cacheprovider tests/scenario_ota_fleet.py || status=1; \
	mkdir -p scenarios-output/manipulator; \
	$(PY) -m floorloop.tools.cli cell name-tags --sim --sheets 10 --faults --out scenarios-output/manipulator || status=1; \
	$(PY) -m floorloop.tools.cli cell charge --sim --trials 100 --out scenarios-output/manipulator || status=1; \
	$(PY) -m floorloop.tools.cli cell name-tags cells/workshop_b.toml --sim --sheets 2 --out scenarios-output/workshop_b || status=1; \
	$(PY) -m floorloop.tools.cli cell charge cells/workshop_b.toml --sim --trials 20 --out scenarios-output/workshop_b || status=1; \
	FLOORLOOP_CLOUD_STATIONS=300 FLOORLOOP_CLOUD_HUMANS=300 $(PY) -m pytest -q -p no:cacheprovider tests/test_cloud_detection.py || status=1; \
	$(PY) -m floorloop.tools.cloud_eval --stations 1000 --humans 300 || status=1; \
	FLOORLOOP_CONNECTOR_SETS=300 $(PY) -m pytest -q -s -p no:cacheprovider tests/test_socket_fusion.py || status=1; \
	mkdir -p scenarios-output/laser; FLOORLOOP_FIGURES_DIR=scenarios-output/laser FLOORLOOP_SCAN_TRIALS=1000 FLOORLOOP_SCAN_GLOBAL_TRIALS=1000 \
	  FLOORLOOP_TILT_FULL=1 FLOORLOOP_PASSING_TRIALS=100 $(PY) -m pytest -q -s -p no:cacheprovider \
	  tests/test_scan_identification.py tests/test_tilted_scanner.py tests/test_passing.py || status=1; \
	FLOORLOOP_HUMAN_FIELD_TRIALS=10 $(PY) -m pytest -q -p no:cacheprovider tests/test_human_safety_fields.py || status=1; \
	FLOORLOOP_HUMAN_AWARE_CELLS=1 $(PY) -m pytest -q -s -p no:cacheprovider tests/test_human_aware_navigation.py -k another_cell || status=1; \
	exit $$status

bench: build
	$(PY) -m floorloop.tools.cli bench
	$(PY) -m floorloop.tools.bench_perception
	$(PY) -m floorloop.tools.bench_fleet
	$(PY) -m floorloop.sim_bridge.bench
	$(PY) -m floorloop.sim_bridge.cameras.render_bench
	$(PY) -m floorloop.sim_bridge.mir.bench
	$(PY) -m floorloop.sim_bridge.server_bench
	$(PY) -m floorloop.tools.bench_flash
	$(PY) -m floorloop.sim_bridge.sensors.bench
	$(PY) -m floorloop.tools.bench_clouds
	$(PY) -m floorloop.tools.bench_scan_identification
	$(PY) -m floorloop.tools.bench_ui

clean:
	rm -rf $(BUILD)
