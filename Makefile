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

.PHONY: all deps build test test-cpp test-python cross-size fuzz-build fuzz-smoke fuzz demo bench clean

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

test: test-cpp test-python cross-size fuzz-smoke

test-cpp: build
	ctest --test-dir $(BUILD) --output-on-failure

test-python: build
	$(PY) -m pytest

# The codec as the ESP8266 gets it: cross-compiled with Debian's lx106 toolchain, size printed.
cross-size: deps
	mkdir -p $(BUILD)/xtensa
	xtensa-lx106-elf-g++ $(XTENSA_FLAGS) -c protocol/cpp/xtensa_check.cpp -o $(BUILD)/xtensa/protocol_codec.o
	xtensa-lx106-elf-size $(BUILD)/xtensa/protocol_codec.o
	@! xtensa-lx106-elf-objdump -h $(BUILD)/xtensa/protocol_codec.o | grep -E "\.(ctors|init_array)" || (echo "global constructors in the codec" && false)

fuzz-build: $(BUILD)/fuzz/fuzz_decode

$(BUILD)/fuzz/fuzz_decode: protocol/fuzz/fuzz_decode.cpp $(PROTOCOL_HEADERS) | deps
	mkdir -p $(BUILD)/fuzz
	clang++ $(FUZZ_FLAGS) $< -o $@

# A bounded smoke run of every fuzzer (make fuzz runs them longer); fails on any finding.
fuzz-smoke: build fuzz-build
	$(PY) -m floorloop.protocol.fuzz.run --seconds $(FUZZ_SECONDS)

fuzz: build fuzz-build
	$(PY) -m floorloop.protocol.fuzz.run --seconds 300

demo: build
	$(PY) -m floorloop.tools.cli demo

bench: build
	$(PY) -m floorloop.tools.cli bench

clean:
	rm -rf $(BUILD)
