"""`floorloop run`'s status at idle is the truth: 10 s after a mission every robot's link is up and its
round trip measured (the drivers are serviced between missions, each frame taken as it arrives), not
DOWN with the last mission's round trip. No bound on the figure: the machine's load sets it."""
import re

from floorloop.host.recording import read_recording
from floorloop.tools import run


def test_status_after_ten_seconds_idle(capsys, tmp_path):
    status = run.main(["--sim", "--status-period", "30", "--record", str(tmp_path / "run.jsonl"), "--do", "go 1 17",
                       "--do", "idle 10", "--do", "status", "--do", "quit"])
    out = capsys.readouterr().out
    assert status == 0
    idle = out[out.rindex("> status"):]
    print(idle)
    lines = [line for line in idle.splitlines() if line.startswith("robot ")]
    assert len(lines) == 3
    rtts_ms = [float(m.group(1)) for m in (re.search(r"link up, loss +\d+%, rtt +([\d.]+) ms", line) for line in lines)
               if m]
    assert len(rtts_ms) == 3, lines
    assert all(re.search(r"battery \d+\.\d\d V", line) for line in lines)
    print(f"idle round trips: {rtts_ms} ms (the emulated robots answer at the sim's real-time step)")
    # The recording sees the idle time too: link records with a round trip and telemetry, every robot.
    records = read_recording(tmp_path / "run.jsonl")
    ended = max(r["t_s"] for r in records if r["kind"] == "event" and "mission_end" in (r.get("detail") or {}))
    idle = [r for r in records if r["t_s"] > ended + 1.0]
    links = [r for r in idle if r["kind"] == "link"]
    print(f"recorded at idle: {len(links)} link records, {sum(r['kind'] == 'telemetry' for r in idle)} telemetry")
    for robot_id in range(3):
        mine = [r for r in links if r["robot_id"] == robot_id]
        assert len(mine) >= 20 and all(r["rtt_s"] is not None and r["loss"] < 0.5 for r in mine[-10:])
        assert len({r["rtt_s"] for r in mine}) > 1  # round trips measured at idle, not the mission's last one
        assert any(r["kind"] == "telemetry" and r["robot_id"] == robot_id for r in idle)
