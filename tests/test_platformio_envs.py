"""platformio.ini's environments (issue 11): the ESP8266 platform pinned, warnings only for our
code, plain `pio test` running nothing on the chip, and [env:native] able to link its GoogleTest
suites. PlatformIO's registry is out of reach here, so the native env's link is reproduced with
g++ as PlatformIO does it: the sources build_src_filter selects (test_build_src = yes), the C++
files in the test folder's root (firmware/test/gtest_main.cpp, the suites' main()) and one suite,
against libgtest without its gtest_main."""
import configparser
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ini() -> configparser.ConfigParser:
    parser = configparser.ConfigParser(inline_comment_prefixes=(";",), comment_prefixes=(";", "#"),
                                       interpolation=None)
    parser.read(ROOT / "platformio.ini")
    return parser


def setting(ini: configparser.ConfigParser, env: str, name: str) -> str:
    """A setting of [env:<env>], following `extends` and then [env] as PlatformIO does."""
    section = f"env:{env}"
    while section is not None:
        if ini.has_option(section, name):
            return ini.get(section, name)
        section = ini.get(section, "extends", fallback=None)
    return ini.get("env", name, fallback="")


def esp8266_envs(ini: configparser.ConfigParser) -> list[str]:
    return [s[4:] for s in ini.sections() if s.startswith("env:") and setting(ini, s[4:], "platform") != "native"]


def test_the_esp8266_platform_is_pinned(ini):
    assert esp8266_envs(ini) == ["d1_mini", "nodemcuv2"]
    for env in esp8266_envs(ini):
        assert re.fullmatch(r"espressif8266@\d+\.\d+\.\d+", setting(ini, env, "platform")), env


def test_warnings_reach_only_our_code(ini):
    assert {"-Wall", "-Wextra"} <= set(ini.get("env", "build_src_flags").split())
    for env in [s[4:] for s in ini.sections() if s.startswith("env:")]:
        assert "-Wall" not in setting(ini, env, "build_flags").split(), env  # would reach the core and GoogleTest


def test_plain_pio_test_runs_nothing_on_the_chip(ini):
    defaults = ini.get("platformio", "default_envs").split(",")
    assert {env.strip() for env in defaults} <= set(esp8266_envs(ini))
    for env in esp8266_envs(ini):
        assert setting(ini, env, "test_ignore").strip() == "*", env


def test_the_native_env_builds_the_core_for_its_tests(ini):
    assert setting(ini, "native", "test_framework") == "googletest"
    assert setting(ini, "native", "test_build_src") == "yes"
    root_sources = sorted((ROOT / ini.get("platformio", "test_dir")).glob("*.cpp"))
    assert [p.name for p in root_sources] == ["gtest_main.cpp"]
    assert "RUN_ALL_TESTS()" in root_sources[0].read_text()


def native_sources(ini: configparser.ConfigParser) -> list[Path]:
    src_dir = ROOT / ini.get("platformio", "src_dir")
    sources = []
    for pattern in re.findall(r"\+<([^>]+)>", setting(ini, "native", "build_src_filter")):
        path = src_dir / pattern
        sources += sorted(path.rglob("*.cpp")) if pattern.endswith("/") else [path]
    return sources


def test_the_native_env_links_and_runs_a_suite_with_its_own_main(ini, tmp_path):
    compiler = shutil.which("g++")
    assert compiler, "g++ builds the firmware's host tests"
    test_dir = ROOT / ini.get("platformio", "test_dir")
    suite = test_dir / "test_board"
    flags = setting(ini, "native", "build_flags").split()
    command = [compiler, *flags, "-DPIO_UNIT_TESTING", f"-I{test_dir}", f"-I{suite}",
               *map(str, native_sources(ini)), *map(str, test_dir.glob("*.cpp")), *map(str, suite.glob("*.cpp")),
               "-lgtest", "-lpthread", "-o", str(tmp_path / "test_board")]
    built = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr[-3000:]
    ran = subprocess.run([str(tmp_path / "test_board")], capture_output=True, text=True, timeout=60)
    print(ran.stdout.strip().splitlines()[-1])
    assert ran.returncode == 0, ran.stdout[-3000:]
    assert "Running main() from" not in ran.stdout, "linked GoogleTest's gtest_main, not firmware/test/gtest_main.cpp"
    assert "[  PASSED  ]" in ran.stdout
