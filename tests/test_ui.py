"""The operator's web interface (host/ui/) against the emulated cell, through its real server:
httpx on the REST API (no token, bad input, floods: refused and nothing moves, against the
emulator's ground truth), the live feed on a WebSocket, and the page itself in headless Chromium
(Debian's chromium and chromium-driver, through Selenium): robots drawn where the tracker has them,
a click on a robot and a target drives it there, the e-stop latches every robot, no token -> the
page says 401, a screenshot with moving robots in the demo's output folder."""
import asyncio
import json
import math
import time
from pathlib import Path

import httpx
import pytest
import websockets
from synthetic_runs import write_synthetic_run
from waiting import wait_for

from floorloop.cells import zenoh_keys
from floorloop.tools import plot
from floorloop.tools.demo import DEMO_OUT
from floorloop.tools.experiments import BAR_P95_MM
from floorloop.tools.ui import emulated_ui
from floorloop.tools.ui_browser import chromium_available, headless_chromium

REPO_CELLS = Path(__file__).resolve().parents[1] / "cells"
TOKEN = "test-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ESTOP_BAR_MS = 200.0


class OnePerson:
    """The humans hook's contract (live.py), as the human detection will fill it: one person, and a
    malformed entry the interface must drop."""

    def humans(self):
        return [{"id": "p1", "x_m": 7.0, "y_m": 5.0, "t_s": time.monotonic()}, {"id": "bad", "x_m": float("nan")}]


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    results = tmp_path_factory.mktemp("results")
    write_synthetic_run(results / "experiment.jsonl")
    assert plot.main([str(results / "experiment.jsonl"), "--out", str(results)]) == 0
    with emulated_ui(token=TOKEN, results=results, humans=OnePerson()) as (running, sim, fleet):
        client = httpx.Client(base_url=running.url, timeout=10.0)
        try:
            yield running, sim, fleet, client
        finally:
            client.close()


@pytest.fixture(scope="module")
def browser():
    if not chromium_available():
        pytest.fail("chromium and chromium-driver are needed (tools/install-system-deps.sh installs them)")
    with headless_chromium() as driver:
        yield driver


def truth_positions(sim) -> dict[int, tuple[float, float]]:
    return {r["id"]: (r["x_m"], r["y_m"]) for r in sim.truth()["robots"]}


def state(client) -> dict:
    return client.get("/api/state", headers=AUTH).json()


def robot_states(client) -> dict[int, str]:
    return {r["id"]: r["state"] for r in state(client)["robots"]}


def wait_idle(client, what="missions to end"):
    wait_for(lambda: not state(client)["busy"], what, timeout_s=60)


# ------------------------------------------------------------------------------ REST and the live feed

def test_no_token_no_access(ui):
    running, sim, fleet, client = ui
    for headers in ({}, {"Authorization": "Bearer wrong-token-0123456789"}, {"Authorization": TOKEN}):
        for method, path in (("GET", "/api/state"), ("GET", "/api/layout"), ("POST", "/api/estop"),
                             ("POST", "/api/robots/0/go"), ("GET", "/api/cameras/cam0.jpg")):
            response = client.request(method, path, headers=headers, json={"target": 12})
            assert response.status_code == 401, (method, path, headers, response.text)
            assert "token" in response.json()["error"]
    assert all(s != "ESTOP" for s in robot_states(client).values())  # the refused e-stop did nothing

    async def live(url):
        async with websockets.connect(url) as ws:
            return await ws.recv()
    base = running.url.replace("http://", "ws://") + "api/live"
    with pytest.raises(websockets.InvalidStatus) as refused:
        asyncio.run(live(base + "?token=nope"))
    assert refused.value.response.status_code == 401
    first = json.loads(asyncio.run(live(base + "?token=" + TOKEN)))
    assert first["type"] == "layout" and {r["id"] for r in first["robots"]} == set(fleet.drivers)
    assert client.get("/").status_code == 200  # the page itself holds no data: it asks for the token


def test_bad_commands_are_refused_and_nothing_moves(ui):
    running, sim, fleet, client = ui
    before = truth_positions(sim)
    bad = [
        ("/api/robots/9/go", {"target": 12}, 404, "no robot 9"),
        ("/api/robots/x/go", {"target": 12}, 404, "no robot"),
        ("/api/robots/0/go", {"target": 99}, 404, "no target 99"),
        ("/api/robots/0/go", {"target": "12"}, 404, "no target '12'"),
        ("/api/robots/0/go", {"target": True}, 404, "no target True"),
        ("/api/robots/0/go", {}, 400, "target"),
        ("/api/robots/0/go", {"target": 12, "speed": 9}, 400, "unknown field"),
        ("/api/all", {"targets": [11, 11, 12]}, 400, "each target once"),
        ("/api/all", {"targets": [11, 99]}, 404, "no target 99"),
        ("/api/all", {"targets": "11"}, 400, "list"),
        ("/api/mir/go", {"position": "Nowhere"}, 404, "no position 'Nowhere'"),
        ("/api/mir/go", {"x_m": "nan", "y_m": 1}, 400, "finite"),
        ("/api/workflows/nonsense/start", {}, 404, "no workflow"),
    ]
    for path, body, status, text in bad:
        response = client.post(path, json=body, headers=AUTH)
        print(f"POST {path} {body} -> {response.status_code} {response.json()['error']}")
        assert response.status_code == status and text in response.json()["error"], (path, response.text)
    for raw, status in ((b"{not json", 400), (b"[1, 2]", 400), (b"\xff\xfe", 400), (b"{" * 20000, 413)):
        response = client.post("/api/robots/0/go", content=raw, headers={**AUTH, "Content-Type": "application/json"})
        assert response.status_code == status and not response.json()["ok"], response.text
    # A flood: the budget (10 a second, bursts of 20) refuses the excess; the e-stop is never refused.
    codes = [client.post("/api/robots/0/go", json={"target": 99}, headers=AUTH).status_code for _ in range(60)]
    print(f"flood of 60 commands: {codes.count(429)} refused as a flood, {codes.count(404)} as unknown targets")
    assert codes.count(429) > 0 and set(codes) <= {404, 429}
    time.sleep(1.0)
    after = truth_positions(sim)
    moved_mm = max(math.dist(before[i], after[i]) for i in before) * 1000
    print(f"largest move of a robot over the refused commands (ground truth): {moved_mm:.3f} mm")
    assert moved_mm < 1.0
    assert not state(client)["busy"] and all(r["mission"] is None for r in state(client)["robots"])
    events = client.get("/api/events", headers=AUTH).json()["events"]
    assert any("refused: no robot 9" in e["text"] for e in events)
    time.sleep(2.0)  # the budget refills before the next test's commands


def test_live_feed_and_manipulator(ui):
    running, sim, fleet, client = ui

    async def messages(n):
        url = running.url.replace("http://", "ws://") + "api/live?token=" + TOKEN
        async with websockets.connect(url) as ws:
            return [json.loads(await ws.recv()) for _ in range(n)]
    received = asyncio.run(messages(12))
    states = [m for m in received if m["type"] == "state"]
    assert len(states) >= 5 and all(len(s["robots"]) == len(fleet.drivers) for s in states)
    assert states[-1]["humans"] == [{"id": "p1", "x_m": 7.0, "y_m": 5.0, "t_s": states[-1]["humans"][0]["t_s"]}]

    async def garbage_then_listen():
        url = running.url.replace("http://", "ws://") + "api/live?token=" + TOKEN
        async with websockets.connect(url) as ws:
            for i in range(300):  # a flood of junk the page never sends: read and dropped
                await ws.send(b"\xff\x00" * i if i % 2 else "{not json" * i)
            after = [json.loads(await ws.recv())["type"] for _ in range(30)]
        async with websockets.connect(url) as ws:  # past the size limit: that client's feed is closed
            await ws.send("x" * 100_000)
            with pytest.raises(websockets.ConnectionClosed):
                for _ in range(200):
                    await ws.recv()
        return after
    assert asyncio.run(garbage_then_listen()).count("state") >= 10
    assert len(asyncio.run(messages(3))) == 3  # and the server serves new clients
    manipulator = wait_for(lambda: (state(client)["manipulator"] or {}).get("ur"), "the manipulator's state")
    full = state(client)["manipulator"]
    print(f"manipulator: MiR {full['mir'].get('state')}, UR {manipulator.get('robot_mode')}, "
          f"stations {sorted(full['stations'])}")
    assert "battery_percent" in full["mir"] and set(full["stations"]) == {"printer", "laser_cutter", "charger"}
    assert client.post("/api/mir/pause", headers=AUTH).status_code == 200
    assert client.post("/api/mir/continue", headers=AUTH).status_code == 200
    assert client.post("/api/mir/go", json={"position": "Home"}, headers=AUTH).status_code == 200  # where it starts
    wait_for(lambda: any(e["text"] == "MiR to Home: done" for e in client.get("/api/events", headers=AUTH).json()["events"]),
             "the MiR's mission to Home", timeout_s=60)
    workflows = {w["name"]: w for w in state(client)["workflows"]}
    print("workflows: " + ", ".join(f"{n} {'available' if w['available'] else 'not available'}"
                                    for n, w in workflows.items()))
    for name in ("name_tags", "charging"):
        if not workflows[name]["available"]:
            response = client.post(f"/api/workflows/{name}/start", headers=AUTH)
            assert response.status_code == 501 and "not available" in response.json()["error"]
    if workflows["charging"]["available"]:
        # The emulated gripper starts not activated: the workflow refuses before anything moves, and says why.
        assert workflows["charging"]["steps"]
        assert client.post("/api/workflows/charging/start", headers=AUTH).status_code == 200
        ended = wait_for(lambda: next(w for w in state(client)["workflows"] if w["name"] == "charging")["state"]
                         not in ("idle", "running") and state(client)["workflows"], "the charging workflow to end")
        charging = next(w for w in ended if w["name"] == "charging")
        print(f"charging workflow with the gripper not activated: {charging['state']}: {charging['message']}")
        assert charging["state"] == "refused" and "gripper is not activated" in charging["message"]
        assert client.post("/api/workflows/charging/abort", headers=AUTH).status_code == 409  # not running
    results = client.get("/api/results", headers=AUTH).json()
    assert results["available"] and results["table"][0]["mode"] == "parallel" and results["plots"]
    assert client.get(f"/api/results/plots/{results['plots'][0]}", headers=AUTH).status_code == 200
    assert client.get("/api/results/plots/..%2F..%2Fetc%2Fpasswd", headers=AUTH).status_code == 404
    jpeg = client.get("/api/cameras/cam0.jpg", headers=AUTH)
    assert jpeg.status_code == 200 and jpeg.content[:2] == b"\xff\xd8"


# ------------------------------------------------------------------------------ the page in Chromium

def page_robots(browser) -> dict[int, dict]:
    return browser.execute_script(
        "const out = {}; document.querySelectorAll('#robots-layer .robot').forEach(g => {"
        " out[g.dataset.robotId] = {x: g.dataset.xM, y: g.dataset.yM, state: g.dataset.state}; }); return out;")


def robots_drawn(browser) -> bool:
    drawn = page_robots(browser)
    return bool(drawn) and all(r["x"] for r in drawn.values())


def open_page(browser, running, with_token=True):
    browser.get(running.url + "static/style.css")  # same origin, no page script: its stored token is cleared
    browser.execute_script("sessionStorage.clear();")
    browser.get(running.url_with_token if with_token else running.url)


def test_the_page_draws_the_robots_where_the_tracker_has_them(ui, browser):
    running, sim, fleet, client = ui
    open_page(browser, running)
    wait_for(lambda: robots_drawn(browser), "robots drawn on the page")
    drawn, tracked = page_robots(browser), fleet.poses()
    errors_mm = {i: math.dist((float(drawn[str(i)]["x"]), float(drawn[str(i)]["y"])), tracked[i][:2]) * 1000
                 for i in tracked}
    print("page vs tracker: " + ", ".join(f"robot {i} {e:.2f} mm" for i, e in errors_mm.items()))
    assert max(errors_mm.values()) < 10.0
    assert browser.find_element("css selector", "#estop").is_displayed()
    humans = browser.execute_script(  # redrawn every tick: read in one go
        "return [...document.querySelectorAll('#humans-layer .human')].map(h => h.dataset.humanId)")
    assert humans == ["p1"]  # the malformed one is dropped


def test_click_a_robot_then_a_target_drives_it_there(ui, browser):
    running, sim, fleet, client = ui
    open_page(browser, running)
    wait_for(lambda: robots_drawn(browser), "robots drawn")
    browser.find_element("css selector", "#robot-0").click()
    browser.find_element("css selector", "#target-11").click()
    wait_for(lambda: (state(client)["robots"][0]["mission"] or {}).get("state") == "driving", "robot 0 driving")
    # While it drives: the screenshot with a moving robot, for the demo's output folder.
    wait_for(lambda: abs(next(r for r in sim.truth()["robots"] if r["id"] == 0)["linear_m_s"]) > 0.05, "robot 0 moving")
    DEMO_OUT.mkdir(exist_ok=True)
    shot = DEMO_OUT / "ui_browser_test.png"
    browser.save_screenshot(str(shot))
    print(f"screenshot with robot 0 moving: {shot}")
    assert shot.stat().st_size > 10_000
    wait_idle(client, "robot 0's mission")
    mission = state(client)["robots"][0]["mission"]
    target = fleet.cell.target_positions_m[11]
    error_mm = math.dist(truth_positions(sim)[0], target) * 1000
    print(f"robot 0 sent by two clicks to target 11: {mission['state']} in {mission['elapsed_s']} s, "
          f"{error_mm:.2f} mm from it (ground truth; bar {BAR_P95_MM} mm)")
    assert mission["state"] == "done" and error_mm < BAR_P95_MM


def test_estop_button_latches_every_robot(ui, browser):
    running, sim, fleet, client = ui
    open_page(browser, running)
    wait_for(lambda: robots_drawn(browser), "robots drawn")
    browser.find_element("css selector", "#all").click()
    wait_for(lambda: state(client)["busy"] and any(abs(r["linear_m_s"]) > 0.05 for r in sim.truth()["robots"]),
             "robots moving")
    clicked_s = time.monotonic()
    browser.find_element("css selector", "#estop").click()
    report = wait_for(lambda: client.get("/api/estop/last", headers=AUTH).json()["report"], "the e-stop's latch report")
    wall_ms = (time.monotonic() - clicked_s) * 1000
    print(f"e-stop: latched on every robot {report['all_latched']}; per robot (robot clock / host clock, ms): "
          + ", ".join(f"{i}: {v['robot_clock_ms']} / {v['host_clock_ms']}" for i, v in report["robots"].items())
          + f"; click to report in the test (wall clock, under load, not asserted): {wall_ms:.0f} ms")
    assert report["all_latched"]
    # The robots' own clocks (their telemetry uptime, sim time): from the last telemetry before the
    # command to the first that says ESTOP; an upper bound by one telemetry period (20 ms).
    assert report["worst_robot_clock_ms"] < ESTOP_BAR_MS
    assert set(robot_states(client).values()) == {"ESTOP"}
    wait_for(lambda: {r["state"] for r in page_robots(browser).values()} == {"ESTOP"}, "the page showing ESTOP")
    assert "ESTOP" in browser.find_element("css selector", "#robots").text
    time.sleep(0.5)
    speeds = [abs(r["linear_m_s"]) for r in sim.truth()["robots"]]
    print(f"robot speeds 0.5 s after the e-stop (ground truth): {', '.join(f'{v:.4f}' for v in speeds)} m/s")
    assert max(speeds) < 0.01
    browser.find_element("css selector", "#clear").click()
    wait_for(lambda: "ESTOP" not in robot_states(client).values(), "the e-stop cleared")


def test_the_page_without_the_token_says_401(ui, browser):
    running, sim, fleet, client = ui
    open_page(browser, running, with_token=False)
    banner = wait_for(lambda: browser.find_element("css selector", "#auth").is_displayed()
                      and browser.find_element("css selector", "#auth"), "the 401 banner")
    print(f"page without the token: {banner.text!r}")
    assert "401" in banner.text
    assert not robots_drawn(browser)  # nothing drawn: no state reached the page


def test_cameras_and_results_on_the_page(ui, browser):
    running, sim, fleet, client = ui
    open_page(browser, running)
    wait_for(lambda: browser.execute_script(
        "return [...document.querySelectorAll('#cameras img')].every(i => i.naturalWidth > 0)"), "camera views")
    wait_for(lambda: "parallel" in browser.find_element("css selector", "#results").text, "the results table")
    plots = wait_for(lambda: browser.execute_script(
        "return [...document.querySelectorAll('#plots img')].filter(i => i.naturalWidth > 0).length"), "the plots")
    print(f"camera views loaded; results table and {plots} plots shown")
    assert plots >= 1


def test_a_cell_without_the_manipulator(browser):
    """The reference's six-robot cell: no MiR, arm or stations; the page and the API say so."""
    with emulated_ui(REPO_CELLS / "reference_six.toml", token=TOKEN) as (running, sim, fleet):
        client = httpx.Client(base_url=running.url, timeout=10.0)
        layout = client.get("/api/layout", headers=AUTH).json()
        assert not layout["manipulator"] and layout["mir"] is None and len(layout["robots"]) == 6
        assert state(client)["manipulator"] is None
        response = client.post("/api/mir/go", json={"position": "Home"}, headers=AUTH)
        assert response.status_code == 503 and "no MiR" in response.json()["error"]
        assert client.post("/api/workflows/charging/start", headers=AUTH).status_code == 501
        open_page(browser, running)
        wait_for(lambda: len(page_robots(browser)) == 6 and robots_drawn(browser), "six robots drawn")
        drawn, tracked = page_robots(browser), fleet.poses()
        worst_mm = max(math.dist((float(drawn[str(i)]["x"]), float(drawn[str(i)]["y"])), tracked[i][:2]) * 1000
                       for i in tracked)
        text = browser.find_element("css selector", "#manipulator").text
        print(f"reference_six: 6 robots drawn, worst {worst_mm:.2f} mm from the tracker; manipulator panel: {text!r}")
        assert worst_mm < 10.0 and "no manipulator" in text
        client.close()


def test_the_page_shows_the_people_the_mirs_scanners_track_and_the_workflows_watch_them():
    """No humans source given: the interface's own, the MiR's scanners' people watch, which the workflows
    it starts go round and stop for."""
    with emulated_ui(token=TOKEN) as (running, sim, fleet):
        client = httpx.Client(base_url=running.url, timeout=10.0)
        try:
            drawn = wait_for(lambda: state(client)["humans"], "a person on the page", 20.0)
            reply = next(iter(sim.session.get(zenoh_keys.manipulator_control(sim.cell_name, "state"), timeout=5.0)))
            walking = json.loads(reply.ok.payload.to_bytes())["floor"]["humans"]
        finally:
            client.close()
        gaps = {name: min(math.dist((p["x_m"], p["y_m"]), (h["x_m"], h["y_m"])) for h in drawn)
                for name, p in walking.items()}
        workflow = running.ctx.workflows._workflows["charging"]
        print(f"the page's people {[(h['id'], round(h['x_m'], 2), round(h['y_m'], 2)) for h in drawn]}; "
              f"the emulator's {walking}; nearest drawn to each (m) { {n: round(g, 3) for n, g in gaps.items()} }")
        assert gaps and max(gaps.values()) < 0.8  # the operator walks at 0.8 m/s: the state and the truth a moment apart
        assert workflow._as_manipulator().people is not None
