"""The layout rules of ../shared/DESIGN.md and docs/architecture.md that code can break."""
import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).parents[1]
PYTHON_FOLDERS = ("protocol", "cells", "sim_bridge", "host", "tools", "tests")
LONG_FILE_LINES = 450
GENERATED = {"protocol/messages.py", "protocol/tables.py"}


def python_files(*folders: str) -> list[Path]:
    return sorted(p for folder in folders for p in (REPO / folder).rglob("*.py"))


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, absolute (relative imports are refused by ruff.toml)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module if node.level == 0 else "." * node.level + node.module)
            names |= {f"{node.module}.{alias.name}" for alias in node.names}
    return names


def ours(path: Path) -> set[str]:
    return {m for m in imported_modules(path) if m.startswith("floorloop.")}


def offenders(folders: tuple[str, ...], forbidden: str, skip_tests: bool = False) -> dict[str, list[str]]:
    found = {}
    for path in python_files(*folders):
        if skip_tests and "tests" in path.relative_to(REPO).parts:
            continue
        bad = sorted(m for m in ours(path) if re.match(forbidden, m))
        if bad:
            found[str(path.relative_to(REPO))] = bad
    return found


def test_imports_are_absolute():
    relative = [str(p.relative_to(REPO)) for p in python_files(*PYTHON_FOLDERS)
                if any(m.startswith(".") for m in imported_modules(p))]
    assert not relative


def test_host_never_imports_the_emulator():
    """The host cannot tell the emulator from the hardware: nothing in host/ imports sim_bridge."""
    assert not offenders(("host",), r"floorloop\.sim_bridge")


def test_protocol_uses_nothing_of_ours():
    assert not offenders(("protocol",), r"floorloop\.(?!protocol)", skip_tests=True)


def test_the_cell_contract_uses_nothing_but_the_protocol():
    """cells/ (the cell file's loader, the zenoh key space) is what host and emulator agree on."""
    assert not offenders(("cells",), r"floorloop\.(?!cells|protocol)")


def test_tools_reach_the_emulator_only_through_its_command():
    """tools/ use protocol/, cells/ and host/; the emulator runs as `floorloop sim` in its own process."""
    assert not offenders(("tools",), r"floorloop\.sim_bridge")


def test_nothing_below_tools_imports_tools():
    assert not offenders(("protocol", "cells", "sim_bridge", "host"), r"floorloop\.tools", skip_tests=True)


@pytest.mark.parametrize("lower, higher", [
    ("drivers", r"vision|fleet|manipulation|ui"),
    ("vision", r"fleet|manipulation|ui"),
    ("fleet", r"manipulation|ui"),
    ("manipulation", r"fleet|ui"),
])
def test_host_layers_point_one_way(lower, higher):
    """fleet -> vision -> drivers, never back; the workflows and the UI sit on top."""
    assert not offenders((f"host/{lower}",), rf"floorloop\.host\.({higher})\b")


@pytest.mark.parametrize("family", ["robots", "ur", "mir", "end_effectors", "fieldbus", "bootloader", "sensors",
                                    "workpieces"])
def test_emulated_device_families_do_not_reach_into_each_other(family):
    """A device family uses the shared plumbing (fieldbus/, the clock, geometry), never another family's
    internals; the runner and manipulator.py couple them in the world. Cameras render the robots' world."""
    others = "|".join(f for f in ("robots", "cameras", "ur", "mir", "end_effectors", "sensors", "workpieces")
                      if f != family)
    assert not offenders((f"sim_bridge/{family}",), rf"floorloop\.sim_bridge\.({others})\b", skip_tests=True)


def test_long_files_say_why():
    """A Python file over ~450 lines says in its docstring why it is not split (firmware/'s scripts too)."""
    unexplained = []
    for path in python_files(*PYTHON_FOLDERS, "firmware"):
        relative = str(path.relative_to(REPO))
        if relative in GENERATED or len(path.read_text().splitlines()) <= LONG_FILE_LINES:
            continue
        docstring = ast.get_docstring(ast.parse(path.read_text())) or ""
        if "not split" not in docstring.lower():
            unexplained.append(relative)
    assert not unexplained


def test_zenoh_keys_and_configs_are_built_in_one_place():
    """Every zenoh key is built by cells/zenoh_keys.py and every zenoh config by cells/zenoh_config.py."""
    keys, configs = REPO / "cells" / "zenoh_keys.py", REPO / "cells" / "zenoh_config.py"
    spelled, configured = [], []
    for path in python_files("cells", "protocol", "firmware", "sim_bridge", "host", "tools", "tests"):
        tree = ast.parse(path.read_text(), filename=str(path))
        docstrings = {id(node.value) for node in ast.walk(tree) if isinstance(node, ast.Expr)}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
                    and node.value.startswith("floorloop/") and not node.value.startswith("floorloop/protocol/")
                    and path not in (keys, Path(__file__))):
                spelled.append(f"{path.relative_to(REPO)}:{node.lineno}")
            if isinstance(node, ast.Attribute) and node.attr == "Config" and path != configs:
                configured.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not spelled, f"zenoh keys spelled outside cells/zenoh_keys.py: {spelled}"
    assert not configured, f"zenoh configs built outside cells/zenoh_config.py: {configured}"


def test_every_package_is_installed():
    """pyproject.toml lists packages one by one (they map onto folders): a new folder must be listed,
    or an installed floorloop (not an editable one) would lack it."""
    import tomllib
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(project["packages"])
    folders = {folder: name for name, folder in project["package-dir"].items()}
    found = set()
    for folder, name in folders.items():
        for init in (REPO / folder).rglob("__init__.py"):
            relative = init.parent.relative_to(REPO / folder)
            if "tests" not in relative.parts:
                found.add(".".join([name, *relative.parts]))
    assert found == listed
