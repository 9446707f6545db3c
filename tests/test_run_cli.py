"""floorloop run against the emulated cell: an operator's commands (a robot to a target, status, all
robots at once, e-stop and clear), as a person would type them."""
from floorloop.tools import run


def test_operator_commands_on_the_emulated_cell(capsys, tmp_path):
    record = tmp_path / "run.jsonl"
    status = run.main(["--sim", "--record", str(record), "--status-period", "3", "--do", "go 1 17", "--do", "status",
                       "--do", "all 11 12 13", "--do", "estop", "--do", "go 0 14", "--do", "clear", "--do", "nonsense",
                       "--do", "quit"])
    out = capsys.readouterr().out
    print(out)
    assert status == 0
    assert "robot 1 -> target 17: done" in out
    assert out.count("battery") >= 6 and "link up" in out
    assert "every robot e-stopped" in out
    # e-stopped robots refuse to move until cleared: the mission cannot succeed
    assert "robot 0 -> target 14: failed" in out
    assert "unknown command 'nonsense'" in out
    assert record.stat().st_size > 0


def test_the_manipulator_workflows_from_the_prompt(capsys):
    """The charging workflow typed at floorloop run's prompt: refused while the gripper is not activated
    (nothing moves), then run through after `arm on`, each step's check on the devices."""
    status = run.main(["--sim", "--do", "charge", "--do", "arm on", "--do", "charge", "--do", "name-tags x",
                       "--do", "quit"])
    out = capsys.readouterr().out
    print(out)
    assert status == 0
    refused, started = out.split("> arm on")
    assert "charging: refused (charging: check the cell: the gripper is not activated)" in refused
    assert "arm on, gripper activated" in started and "charging: done" in started
    steps = [line.split() for line in started.splitlines() if line.startswith("    ")]
    assert len(steps) >= 10 and all("ok" in step for step in steps), steps
    assert "name-tags: invalid literal" in out
