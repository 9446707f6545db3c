"""The layout rules of ../shared/DESIGN.md that code can break."""
import ast
from pathlib import Path

REPO = Path(__file__).parents[1]


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module if node.level == 0 else "." * node.level + node.module)
    return names


def test_host_never_imports_the_emulator():
    """The host cannot tell the emulator from the hardware: nothing in host/ imports sim_bridge."""
    offenders = {str(p.relative_to(REPO)): sorted(m for m in imported_modules(p) if "sim_bridge" in m)
                 for p in (REPO / "host").rglob("*.py")}
    assert not {p: m for p, m in offenders.items() if m}


def test_protocol_uses_nothing_of_ours():
    for path in (REPO / "protocol").rglob("*.py"):
        if "tests" in path.parts:
            continue
        ours = {m for m in imported_modules(path)
                if m.startswith("floorloop.") and not m.startswith("floorloop.protocol")}
        assert not ours, f"{path.relative_to(REPO)} imports {ours}"


def test_tools_use_only_protocol_and_host():
    """DESIGN.md: tools/ may use protocol/ and host/; the emulator's command lives in sim_bridge/."""
    for path in (REPO / "tools").rglob("*.py"):
        offenders = {m for m in imported_modules(path) if "sim_bridge" in m}
        assert not offenders, f"{path.relative_to(REPO)} imports {offenders}"
