#!/usr/bin/env python3
"""Run the firmware's control step on the ESP8266's CPU (Xtensa lx106, under QEMU) and on x86-64,
check that both produce the same outputs bit for bit, and count lx106 instructions per step.

    firmware/test/lx106/run_qemu_test.py [--build-dir DIR] [--steps N] [--no-trace] ...

Steps:
1. Build control_replay.cpp natively (g++ -O2 -ffp-contract=off) and for lx106 (Debian's
   xtensa-lx106-elf-g++, bare metal: start.S, lx106_sim.ld, semihost.c, rom_runtime.c standing
   in for the ESP8266 boot ROM's arithmetic helpers, libgcc, picolibc for memcpy/memset/strlen).
2. Run both; compare the input hash (integer-only generator: must always match), the hash of all
   outputs of all steps, checkpoints every 256 steps and the final outputs. Bit-exact is expected:
   the control code uses only + - * / and comparisons on float (core/control_math.hpp: no libm),
   x86-64 does those in SSE with round-to-nearest-even, and on lx106 they are IEEE-754-exact
   software routines (rom_runtime.c, tested bit for bit in test_rom_runtime.cpp, and libgcc's
   __divsf3/__ltsf2/... ). A difference is a bug (or a contraction/excess-precision build flag),
   so by default it FAILs; --tolerance REL turns it into a bounded comparison for diagnosis.
3. Count instructions per control step. The QEMU run above uses -icount shift=10: the virtual
   clock then advances exactly 1024 ns per executed instruction, and the core's CCOUNT register
   counts that clock at 40 MHz (40.96 ticks per instruction). The program reads CCOUNT around
   every step, and times a loop of known length so that the ratio is measured, not assumed.
   With --trace, QEMU also runs with -singlestep -d exec,nochain, which logs one "Trace" line per
   executed instruction, into a FIFO read here (~3 GB for 3000 steps, never written to disk; ~40 s):
   the instructions between the replay_mark_begin()/replay_mark_end() calls around each step are
   counted and broken down by function (every --profile-every'th step), as a cross-check.
4. Print the ELF's text/data/bss, instructions per step, and the implied CPU share at 200 Hz on an
   80 MHz ESP8266, then PASS or FAIL (exit status 1 on FAIL, 2 on a build or run error).

Not split: it is one standalone script that `make test-lx106` runs by path with the system python3,
outside the floorloop package (the firmware has no Python package to put a second module in), and
its four steps share one set of arguments, one build directory and one report.
"""
from __future__ import annotations

import argparse
import collections
import fcntl
import os
import re
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
FIRMWARE_ROOT = HERE.parent.parent  # the include root: #include "core/wheel_pid.hpp"
REPO_ROOT = FIRMWARE_ROOT.parent

# Out-of-line parts of the control classes, compiled when present (header-only at the time of writing).
CORE_SOURCES = ["core/control_math.cpp", "core/speed_estimator.cpp", "core/wheel_pid.cpp",
                "core/diff_drive.cpp", "core/odometry.cpp"]

# The ESP8266 ROM's helpers (eagle.rom.addr.v6.ld), provided here by rom_runtime.c.
ROM_HELPERS = ["__addsf3", "__subsf3", "__mulsf3", "__floatsisf", "__floatunsisf", "__fixunssfsi",
               "__adddf3", "__subdf3", "__muldf3", "__divdf3", "__extendsfdf2", "__truncdfsf2",
               "__fixdfsi", "__fixunsdfsi", "__floatsidf", "__floatunsidf", "__divsi3", "__udivsi3",
               "__umodsi3", "__divdi3", "__udivdi3", "__umoddi3", "__muldi3", "__umulsidi3"]
DOUBLE_HELPER = re.compile(r"^__\w*df\d?$|^__\w*sfdf2$|^__\w*dfsf2$")

CONTROL_HZ = 200.0
CPU_HZ = 80e6

COMMON_FLAGS = ["-std=c++17", "-ffp-contract=off", "-Wall", "-Wextra", "-Wdouble-promotion"]
LX106_FLAGS = ["-mlongcalls", "-mtext-section-literals", "-ffunction-sections", "-fdata-sections"]
LX106_CXX_FLAGS = ["-fno-exceptions", "-fno-rtti", "-fno-threadsafe-statics"]


class RunError(Exception):
    """A build or run step failed (not a comparison failure)."""


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if proc.returncode != 0:
        raise RunError(f"command failed ({proc.returncode}): {' '.join(map(str, cmd))}\n{proc.stdout}{proc.stderr}")
    if proc.stderr.strip():
        print(proc.stderr.rstrip(), file=sys.stderr)
    return proc


def tool(prefix: str, name: str) -> str:
    path = shutil.which(prefix + name)
    if not path:
        raise RunError(f"{prefix}{name} not found (apt install gcc-xtensa-lx106 binutils-xtensa-lx106)")
    return path


# ----------------------------------------------------------------------------------------- build

def build(args) -> tuple[Path, Path, list[Path]]:
    out = Path(args.build_dir)
    out.mkdir(parents=True, exist_ok=True)
    includes = [f"-I{p}" for p in args.include] + [f"-I{args.firmware_root}", f"-I{HERE}"]
    defines = [f"-DREPLAY_STEPS={args.steps}"]
    core = [Path(args.firmware_root) / s for s in CORE_SOURCES if (Path(args.firmware_root) / s).exists()]

    native = out / "control_replay_native"
    run([args.host_cxx, *COMMON_FLAGS, args.native_opt, *includes, *defines,
         str(HERE / "control_replay.cpp"), *map(str, core), "-o", str(native)])

    gcc, gxx = tool(args.cross_prefix, "gcc"), tool(args.cross_prefix, "g++")
    objs = []
    units = [(HERE / "start.S", gcc, []), (HERE / "rom_runtime.c", gcc, ["-std=c99"]),
             (HERE / "semihost.c", gcc, ["-std=c99"]),
             (HERE / "control_replay.cpp", gxx, [*LX106_CXX_FLAGS, *defines])]
    units += [(src, gxx, LX106_CXX_FLAGS) for src in core]
    for src, compiler, extra in units:
        obj = out / (src.stem + ".o")
        flags = [f for f in COMMON_FLAGS if not (src.suffix != ".cpp" and f.startswith("-std"))]
        # The ROM stand-ins are not firmware code: always optimised for speed, like the ROM.
        opt = "-O2" if src.name == "rom_runtime.c" else args.lx106_opt
        run([compiler, *flags, opt, *LX106_FLAGS, *extra, *includes, "-c", str(src), "-o", str(obj)])
        objs.append(obj)

    elf = out / "control_replay.elf"
    run([gxx, "-nostdlib", "-nostartfiles", "-Wl,--gc-sections", "-T", str(HERE / "lx106_sim.ld"),
         *map(str, objs), f"-L{args.picolibc_lib}", "-Wl,--start-group", "-lc", "-lgcc", "-Wl,--end-group",
         f"-Wl,-Map,{out / 'control_replay.map'}", "-o", str(elf)])
    # objects whose code is the firmware's: the replay program and any core/*.cpp
    firmware_objs = [out / "control_replay.o"] + [out / (src.stem + ".o") for src in core]
    return native, elf, firmware_objs


def nm_symbols(args, path: Path, *flags: str) -> list[list[str]]:
    proc = run([tool(args.cross_prefix, "nm"), *flags, str(path)])
    return [line.split() for line in proc.stdout.splitlines() if line.strip()]


def elf_sizes(args, elf: Path) -> dict[str, int]:
    proc = run([tool(args.cross_prefix, "size"), str(elf)])
    text, data, bss = proc.stdout.splitlines()[1].split()[:3]
    return {"text": int(text), "data": int(data), "bss": int(bss)}


# ------------------------------------------------------------------------------------------- run

def parse_report(stdout: str) -> dict:
    report: dict = {"checkpoints": {}, "final": {}}
    for line in stdout.splitlines():
        key, sep, value = line.partition("=")
        if not sep:
            continue
        if key == "checkpoint":
            step, *words = value.split(",")
            report["checkpoints"][int(step)] = [int(w, 16) for w in words]
        elif key.startswith("final."):
            report["final"][key[len("final."):]] = int(value, 16)
        else:
            report[key] = value
    if report.get("done") != "1":
        raise RunError("replay output incomplete:\n" + stdout[-2000:])
    return report


def qemu_cmd(args, elf: Path) -> list[str]:
    return [args.qemu, "-M", "sim", "-cpu", "lx106", "-nographic", "-semihosting", "-monitor", "none",
            "-serial", "none", "-kernel", str(elf)]


ICOUNT_SHIFT = 10  # 2^10 ns of virtual time per instruction (the largest QEMU accepts)


def ccount_instructions(report: dict) -> dict:
    """Instructions per step from the CCOUNT readings of an -icount run."""
    calib_ticks = int(report["ccount.calib_ticks"], 16)
    calib_insns = int(report["ccount.calib_instructions"])
    if calib_ticks == 0:
        raise RunError("CCOUNT did not advance: not an -icount run?")
    ticks_per_insn = calib_ticks / calib_insns
    empty = int(report["ccount.empty_ticks"], 16)
    total = (int(report["ccount.step_ticks_sum_hi"], 16) << 32) | int(report["ccount.step_ticks_sum_lo"], 16)
    steps = int(report["steps"])
    return {
        "ticks_per_insn": ticks_per_insn,
        "overhead": empty / ticks_per_insn,
        "mean": (total / steps - empty) / ticks_per_insn,
        "min": (int(report["ccount.step_ticks_min"], 16) - empty) / ticks_per_insn,
        "max": (int(report["ccount.step_ticks_max"], 16) - empty) / ticks_per_insn,
    }


def run_qemu(args, elf: Path) -> str:
    cmd = qemu_cmd(args, elf) + ["-icount", f"shift={ICOUNT_SHIFT}"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout)
    except subprocess.TimeoutExpired as e:
        raise RunError(f"QEMU did not finish within {args.timeout} s") from e
    if proc.returncode != 0:
        cause = f" (CPU exception, EXCCAUSE {proc.returncode - 100})" if proc.returncode >= 100 else ""
        raise RunError(f"QEMU exited with {proc.returncode}{cause}\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    return proc.stdout


class TraceCounter:
    """Counts instructions between marker entries in a stream of QEMU "Trace" lines.

    With -singlestep every translation block is one instruction, and with nochain every block
    execution goes through the logged path, so one line = one executed instruction. A line reads
    'Trace 0: 0x7f... [00000000/50001a00/00018004/ff000201] replay_mark_begin'; the second field
    is the guest PC. The count from a begin marker's line up to (not including) the end marker's
    line is that step's instructions plus the markers' own (measured by the empty first pair).
    """

    def __init__(self, begin_pc: int, end_pc: int, functions: dict[int, str], profile_every: int):
        self.begin = b"/%08x/" % begin_pc
        self.end = b"/%08x/" % end_pc
        self.entries = {b"/%08x/" % addr: name for addr, name in functions.items()}
        self.profile_every = profile_every
        self.inside = False
        self.profiling = False
        self.count = 0
        self.pairs = 0
        self.counts: list[int] = []
        self.profile_insns: collections.Counter = collections.Counter()
        self.profile_calls: collections.Counter = collections.Counter()
        self.profiled_steps = 0
        self.total_lines = 0
        self._tail = b""

    def _positions(self, chunk: bytes, needle: bytes, kind: int) -> list[tuple[int, int]]:
        found, pos = [], chunk.find(needle)
        while pos >= 0:
            found.append((pos, kind))
            pos = chunk.find(needle, pos + 1)
        return found

    def _span(self, chunk: bytes, start: int, stop: int) -> None:
        self.count += chunk.count(b"\n", start, stop)
        if self.profiling:
            region = chunk[start:stop]
            for name in re.findall(rb"\] ([^\n]*)\n", region):
                self.profile_insns[name] += 1
            for needle, name in self.entries.items():
                n = region.count(needle)
                if n:
                    self.profile_calls[name] += n

    def feed(self, data: bytes) -> None:
        data = self._tail + data
        cut = data.rfind(b"\n") + 1
        chunk, self._tail = data[:cut], data[cut:]
        self.total_lines += chunk.count(b"\n")
        events = sorted(self._positions(chunk, self.begin, 0) + self._positions(chunk, self.end, 1))
        pos = 0
        for at, kind in events:
            if self.inside:
                self._span(chunk, pos, at)
            pos = at
            if kind == 0:
                self.inside, self.count = True, 0
                # pair 0 is the calibration; profile steps 1, 1 + k, 1 + 2k, ...
                self.profiling = self.pairs > 0 and (self.pairs - 1) % self.profile_every == 0
            elif self.inside:
                self.inside = False
                self.counts.append(self.count)
                self.pairs += 1
                if self.profiling:
                    self.profiled_steps += 1
                self.profiling = False
        if self.inside:
            self._span(chunk, pos, len(chunk))


def trace_instructions(args, elf: Path, functions: dict[str, int]) -> tuple[TraceCounter, str]:
    by_addr = {addr: name for name, addr in functions.items()}
    counter = TraceCounter(functions["replay_mark_begin"], functions["replay_mark_end"], by_addr,
                           args.profile_every)
    with tempfile.TemporaryDirectory(prefix="lx106-trace-") as tmp:
        fifo = Path(tmp) / "trace.fifo"
        os.mkfifo(fifo)
        cmd = qemu_cmd(args, elf) + ["-singlestep", "-d", "exec,nochain", "-D", str(fifo)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        timed_out = threading.Event()

        def kill():
            timed_out.set()
            proc.kill()
            try:  # unblock our open() if QEMU never opened its end
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass

        timer = threading.Timer(args.trace_timeout, kill)
        timer.start()
        try:
            with open(fifo, "rb", buffering=0) as f:
                try:  # fewer, larger writes from QEMU
                    fcntl.fcntl(f, getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)
                except OSError:
                    pass
                while True:
                    data = f.read(1 << 23)
                    if not data:
                        break
                    counter.feed(data)
            stdout, stderr = proc.communicate()
        finally:
            timer.cancel()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    if timed_out.is_set():
        raise RunError(f"traced QEMU run did not finish within {args.trace_timeout} s")
    if proc.returncode != 0:
        raise RunError(f"traced QEMU run exited with {proc.returncode}\n{stderr.decode(errors='replace')[-2000:]}")
    return counter, stdout.decode(errors="replace")


def trace_report(args, elf: Path, functions: dict[str, int], rom_names: set[str], lx106: dict,
                 counts: dict) -> None:
    t = time.monotonic()
    counter, traced_out = trace_instructions(args, elf, functions)
    if parse_report(traced_out)["output_hash"] != lx106["output_hash"]:
        raise RunError("the traced run produced different outputs")
    if counter.pairs != args.steps + 1:
        raise RunError(f"found {counter.pairs} marker pairs in the trace, expected {args.steps + 1}")
    overhead = counter.counts[0]
    per_step = [c - overhead for c in counter.counts[1:]]
    mean = statistics.fmean(per_step)
    # The CCOUNT window also holds the CCOUNT reads and the marker calls, the trace window only the
    # markers; both subtract their own empty measurement, so the results must agree.
    # (The compiler may schedule a few loop instructions inside the CCOUNT window: allow for that.)
    agree = abs(mean - counts["mean"]) <= 10 and abs(max(per_step) - counts["max"]) <= 10
    print(f"trace cross-check: mean {mean:.1f}, median {statistics.median(per_step):.0f}, min {min(per_step)}, "
          f"max {max(per_step)} instructions per step ({counter.total_lines} instructions traced, marker "
          f"overhead {overhead}; {time.monotonic() - t:.0f} s): "
          f"{'agrees with' if agree else 'DIFFERS from'} CCOUNT")
    if not agree:
        raise RunError("trace and CCOUNT instruction counts differ")
    n = counter.profiled_steps
    if not n:
        return
    print(f"  per-step profile (average of {n} steps, every {args.profile_every}th):")
    demangle = shutil.which(args.cross_prefix + "c++filt") or shutil.which("c++filt")
    names = [k.decode() for k in counter.profile_insns]
    pretty = dict(zip(names, run([demangle, *names]).stdout.splitlines())) if demangle else {}
    for raw, insns in counter.profile_insns.most_common(16):
        name = raw.decode()
        calls = counter.profile_calls.get(name, 0)
        origin = ("rom_runtime.c" if name in rom_names else "libgcc" if name.startswith("__")
                  else "picolibc" if name in ("memcpy", "memset", "strlen") else "")
        calls_text = f" ({calls / n:.1f} calls, {insns / calls:.0f}/call)" if calls else ""
        print(f"    {insns / n:7.0f}  {pretty.get(name, name)[:58]:58s} {origin}{calls_text}")
    rom = sum(v for k, v in counter.profile_insns.items() if k.decode() in rom_names)
    libgcc = sum(v for k, v in counter.profile_insns.items()
                 if k.decode().startswith("__") and k.decode() not in rom_names)
    total = sum(counter.profile_insns.values())
    print(f"  in the ROM stand-ins (rom_runtime.c): {100 * rom / total:.0f} %, in libgcc's float helpers "
          f"(__divsf3, comparisons, __fixsfsi): {100 * libgcc / total:.0f} %, the rest is the control code")


# ------------------------------------------------------------------------------------ comparison

def f32(bits: int) -> float:
    return struct.unpack("<f", struct.pack("<I", bits))[0]


def ulp_distance(a: int, b: int) -> int:
    def ordered(u: int) -> int:  # monotonic integer for the float's position on the line
        return u if u < 0x80000000 else 0x80000000 - u
    return abs(ordered(a) - ordered(b))


def compare(native: dict, lx106: dict, tolerance: float | None) -> tuple[bool, bool, list[str]]:
    """Returns (passed, bit_exact, lines)."""
    lines = []
    if native["input_hash"] != lx106["input_hash"]:
        return False, False, [f"input hashes differ ({native['input_hash']} vs {lx106['input_hash']}): the "
                              "integer-only input generator diverged, i.e. integer helpers are wrong"]
    bit_exact = (native["output_hash"] == lx106["output_hash"] and native["final"] == lx106["final"]
                 and native["checkpoints"] == lx106["checkpoints"])
    if bit_exact:
        return True, True, lines
    names = list(native["final"])
    rows = [(f"step {s}", native["checkpoints"][s], lx106["checkpoints"].get(s, [])) for s in native["checkpoints"]]
    rows.append(("final", [native["final"][n] for n in names], [lx106["final"].get(n, 0) for n in names]))
    first = next((label for label, a, b in rows if a != b), "hash only (between checkpoints)")
    lines.append(f"NOT bit-exact: output hashes {native['output_hash']} (x86-64) vs {lx106['output_hash']} "
                 f"(lx106); first differing checkpoint: {first}")
    worst_ok = True
    for i, name in enumerate(names):
        diffs = [(abs(f32(a[i]) - f32(b[i])), ulp_distance(a[i], b[i]), max(abs(f32(a[i])), abs(f32(b[i]))))
                 for _, a, b in rows if len(b) == len(a)]
        if not diffs:
            continue
        worst = max(diffs)
        within = tolerance is not None and all(d <= tolerance * max(1.0, mag) for d, _, mag in diffs)
        worst_ok &= within
        if worst[0] or worst[1]:
            lines.append(f"  {name:15s} max |diff| {worst[0]:.3g} ({max(u for _, u, _ in diffs)} ulp)"
                         + ("" if tolerance is None else ("  within" if within else "  OUTSIDE") + " tolerance"))
    if tolerance is None:
        lines.append("  bit-exactness is expected here (float + - * / and comparisons only, all IEEE-754 "
                     "round-to-nearest on both sides); rerun with --tolerance REL to bound the difference")
        return False, False, lines
    return worst_ok, False, lines


# ------------------------------------------------------------------------------------------ main

def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--build-dir", default=str(REPO_ROOT / "build" / "lx106"))
    p.add_argument("--firmware-root", default=str(FIRMWARE_ROOT), help="include root of core/*.hpp")
    p.add_argument("--include", action="append", default=[], help="extra include dir, searched first")
    p.add_argument("--steps", type=int, default=3000, help="control steps to replay")
    p.add_argument("--cross-prefix", default="xtensa-lx106-elf-")
    p.add_argument("--host-cxx", default="g++")
    p.add_argument("--qemu", default="qemu-system-xtensa")
    p.add_argument("--picolibc-lib", default="/usr/lib/xtensa-lx106-elf/lib")
    p.add_argument("--native-opt", default="-O2")
    p.add_argument("--lx106-opt", default="-O2", help="e.g. -Os, as a size-optimised firmware build")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds for the QEMU run")
    p.add_argument("--trace", action="store_true",
                   help="also count instructions from a full instruction trace, with a per-function profile")
    p.add_argument("--trace-timeout", type=float, default=180.0, help="seconds for the traced QEMU run")
    p.add_argument("--profile-every", type=int, default=10, help="with --trace: profile every Nth step")
    p.add_argument("--tolerance", type=float, default=None,
                   help="accept non-bit-exact outputs within REL * max(1, |value|)")
    args = p.parse_args()
    try:
        return run_all(args)
    except RunError as e:
        print(f"ERROR: {e}", file=sys.stderr)
        print("FAIL")
        return 2


def run_all(args) -> int:
    t0 = time.monotonic()
    native_bin, elf, firmware_objs = build(args)
    print(f"built {native_bin} and {elf} ({args.native_opt} / {args.lx106_opt}, -ffp-contract=off)")

    # What the firmware code itself calls: any double helper means a double crept in.
    called = sorted({s[-1] for obj in firmware_objs for s in nm_symbols(args, obj, "-u")})
    arith = [s for s in called if s.startswith("__")]
    doubles = [s for s in arith if DOUBLE_HELPER.match(s)]
    print(f"arithmetic helpers called by control_replay.o (control code and input generator): "
          f"{' '.join(arith) or 'none'}")
    if doubles:
        print(f"WARNING: the control code uses double ({' '.join(doubles)}); rom_runtime.c provides them, "
              "but on the ESP8266 each double operation costs several times a float one")

    symbols = nm_symbols(args, elf, "-S")
    functions = {s[-1]: int(s[0], 16) for s in symbols if len(s) >= 3 and s[-2] in "TtWw"}
    sizes_by_name = {s[-1]: int(s[1], 16) for s in symbols if len(s) == 4}
    linked_rom = [h for h in ROM_HELPERS if h in functions]
    rom_names = {s[-1] for s in nm_symbols(args, Path(args.build_dir) / "rom_runtime.o") if s[-2] in "Tt"}
    print(f"ROM stand-ins linked from rom_runtime.c: {' '.join(linked_rom)}")

    native = parse_report(run([str(native_bin)]).stdout)
    lx106_out = run_qemu(args, elf)
    lx106 = parse_report(lx106_out)
    passed, bit_exact, lines = compare(native, lx106, args.tolerance)

    print()
    print(f"steps replayed:        {lx106['steps']} (x86-64: {native['steps']})")
    print(f"input hash:            {native['input_hash']} (x86-64)  {lx106['input_hash']} (lx106)")
    print(f"output hash:           {native['output_hash']} (x86-64)  {lx106['output_hash']} (lx106)")
    print(f"non-finite outputs:    {native['nonfinite']} (x86-64)  {lx106['nonfinite']} (lx106)")
    for name, bits in lx106["final"].items():
        mark = "" if native["final"].get(name) == bits else f"   x86-64: {native['final'].get(name, 0):08x}"
        print(f"  final {name:15s} {bits:08x}  {f32(bits):+.7g}{mark}")
    print(f"bit-exact:             {'yes' if bit_exact else 'NO'}")
    for line in lines:
        print(line)

    sz = elf_sizes(args, elf)
    # the control step and the firmware functions the compiler kept out of line
    control = {n: b for n, b in sizes_by_name.items() if "ControlLoop4step" in n or "floorloop8firmware" in n}
    rom_bytes = sum(b for n, b in sizes_by_name.items() if n in rom_names)
    print()
    print(f"lx106 ELF size:        text {sz['text']}  data {sz['data']}  bss {sz['bss']} bytes "
          f"(text includes start-up, vectors, semihosting, stand-ins, libgcc, picolibc)")
    print(f"  control step code:   {sum(control.values())} bytes (ControlLoop::step with the firmware classes, "
          f"{len(control)} functions)")
    print(f"  ROM stand-ins:       {rom_bytes} bytes (on the chip these are in ROM, free)")
    print(f"  control state:       {lx106['control_state_bytes']} bytes of RAM (2 estimators, 2 PIDs, odometry; "
          "on the stack here, hence bss 0)")

    counts = ccount_instructions(lx106)
    mean, worst = counts["mean"], counts["max"]
    print()
    print(f"lx106 instructions per control step: mean {mean:.0f}, min {counts['min']:.0f}, max {worst:.0f} "
          f"(CCOUNT under -icount shift={ICOUNT_SHIFT}: {counts['ticks_per_insn']:.4f} ticks/instruction "
          f"measured, {counts['overhead']:.0f} instructions of measurement overhead subtracted)")
    print(f"CPU share at {CONTROL_HZ:.0f} Hz on an {CPU_HZ / 1e6:.0f} MHz ESP8266: {100 * mean * CONTROL_HZ / CPU_HZ:.2f} % "
          f"on average, {100 * worst * CONTROL_HZ / CPU_HZ:.2f} % for the slowest step")
    print("  assuming ~1 instruction per cycle (lx106: most instructions take 1 cycle; loads, taken branches,\n"
          "  calls and MULL a little more). Code executed from flash through the cache is slower on a miss\n"
          "  (tens of cycles per cache line refill). On the chip the float/int helpers are the ROM's hand-written\n"
          "  assembly, running from ROM; here they are rom_runtime.c (see --trace for their share).")

    if args.trace:
        trace_report(args, elf, functions, rom_names, lx106, counts)

    print()
    print(f"({time.monotonic() - t0:.1f} s)")
    print("PASS" if passed else "FAIL")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
