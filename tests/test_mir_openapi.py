"""Every response of the emulated MiR against the vendor's 2.7.0 REST schema (mir100-openapi-2.7.0.yaml,
the OpenAPI 3 conversion of MiR's REST API PDF, kept in ../shared/reference beside the clone).

The test walks every GET route the emulator serves (its routing table, so a new route is walked without
editing this file), fills each path parameter from the collection above it, and validates the JSON with
openapi-schema-validator's OAS 3.0 validator. It then runs one create/update/delete call per served
POST/PUT/DELETE route and validates those answers too. Each answer must also carry every field the schema
lists for it ("fields complete"). The converted schema has two kinds of known gaps, listed below with
their reason: fields real robots send as null, and collections whose schema names one item.
"""
from __future__ import annotations

import json
import re
import time
from pathlib import Path

import httpx
import pytest
import yaml
from mir_emulated import api_client, running_mir
from openapi_schema_validator import OAS30Validator
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT4

SPEC_FILE = Path(__file__).resolve().parents[1].parent / "shared" / "reference" / "mir100-openapi-2.7.0.yaml"
USER, PASSWORD = "Distributor", "distributor"

# Fields real MiR robots send as null (captured payloads in ../shared/reference/mir-rest-emulation.md:
# an idle /status, a running queue entry, a position without parent, a mission action without scope).
NULLS_REAL_ROBOTS_SEND = {
    "GetStatus": ("mission_queue_id", "mission_queue_url", "user_prompt"),
    "GetMission_queue": ("started", "finished"),
    "GetMission_queue_action": ("finished",),
    "GetMission_queue_actions": ("finished",),
    "GetPosition": ("parent", "parent_id"),
    "GetMission_action": ("scope_reference",),
}
# Fields whose shape in real payloads differs from the converted schema (mir-rest-emulation.md §4.2: a queue
# entry's actions are [{id, url}] as InOrbit's capture shows; an action run's parameters are a {id: value}
# dict, as SAP's Go client and curl scripts read them).
FIELDS_REAL_ROBOTS_SEND_OTHERWISE = {
    ("GetMission_queue", "actions"): {"type": "array", "items": {"type": "object"}},
    ("GetMission_queue_action", "parameters"): {"type": "object"},
    ("GetMission_queue_actions", "parameters"): {"type": "object"},
}
# The PDF's conversion gives one item's schema where the robot answers a list of such items, and a list
# for /users/me, which is the one user (fleet_adapter_mir reads its guid).
LIST_OF_ONE_ITEM_SCHEMA = {"/mission_queue/{}/actions", "/log/error_reports", "/statistics/distance", "/actions"}
ITEM_WHERE_SCHEMA_SAYS_LIST = {"/users/me"}
# Served although not in 2.7.0: later software's Prometheus metrics and footprints.
NOT_IN_2_7_0 = {"/metrics", "/footprints"}


def _in_spec(schema):
    """A path's schema with its refs pointing into the spec document."""
    if isinstance(schema, dict):
        return {k: "spec" + v if k == "$ref" else _in_spec(v) for k, v in schema.items()}
    return [_in_spec(x) for x in schema] if isinstance(schema, list) else schema


def _template(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "{}", path)


@pytest.fixture(scope="module")
def spec() -> dict:
    spec = yaml.safe_load(SPEC_FILE.read_text())
    schemas = spec["components"]["schemas"]
    for name, fields in NULLS_REAL_ROBOTS_SEND.items():
        for field in fields:
            prop = schemas[name]["properties"][field]
            if "$ref" in prop:  # OAS 3.0: nullable does not apply beside a $ref
                schemas[name]["properties"][field] = {"anyOf": [prop, {"enum": [None]}]}
            else:
                prop["nullable"] = True
    for (name, field), schema in FIELDS_REAL_ROBOTS_SEND_OTHERWISE.items():
        schemas[name]["properties"][field] = schema
    return spec


@pytest.fixture(scope="module")
def mir():
    with running_mir() as emulator:
        yield emulator


@pytest.fixture(scope="module")
def http(mir):
    with api_client(mir, **{"Accept-Language": "en_US"}) as client:
        yield client


class Checker:
    """Validates one answer against the schema of its vendor path, method and status."""

    def __init__(self, spec: dict):
        self.spec = spec
        self.paths = {_template(p): p for p in spec["paths"]}
        self.registry = Registry().with_resource("spec", Resource.from_contents(spec, default_specification=DRAFT4))
        self.checked: set[tuple[str, str]] = set()

    def schema_of(self, method: str, template: str, status: int) -> dict | None:
        operation = self.spec["paths"][self.paths[template]][method.lower()]
        content = operation["responses"][str(status)].get("content")
        return content["application/json"]["schema"] if content else None

    def check(self, method: str, template: str, response: httpx.Response, status: int) -> None:
        assert response.status_code == status, (method, response.url, response.text[:300])
        self.checked.add((method, template))
        schema = self.schema_of(method, template, status)
        if schema is None:
            assert response.content == b""
            return
        payload = response.json()
        if method == "GET" and template in LIST_OF_ONE_ITEM_SCHEMA and status == 200:
            assert isinstance(payload, list)
            schema = {"type": "array", "items": schema}
        if template in ITEM_WHERE_SCHEMA_SAYS_LIST and status == 200:
            schema = schema["items"]
        validator = OAS30Validator(_in_spec(schema), registry=self.registry)
        errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(payload)]
        assert not errors, (method, template, errors[:5])
        self._check_complete(method, template, schema, payload)

    def _check_complete(self, method: str, template: str, schema: dict, payload) -> None:
        if schema.get("type") == "array":
            item_schema, items = schema["items"], payload
        else:
            item_schema, items = schema, [payload]
        if "$ref" not in item_schema:
            return
        name = item_schema["$ref"].rsplit("/", 1)[1]
        fields = set(self.spec["components"]["schemas"][name].get("properties", {}))
        for item in items:
            assert not fields - set(item), (method, template, name, sorted(fields - set(item)))


@pytest.fixture(scope="module")
def checker(spec) -> Checker:
    return Checker(spec)


def served(mir) -> list[tuple[str, str]]:
    """(method, path template) of every route the emulator serves."""
    out = []
    for method, pattern, _ in mir.rest.api.routes:
        text = pattern.pattern.removesuffix(r"\Z")
        out.append((method, "/" + re.sub(r"\(\?P<\w+>\[\^/\]\+\)", "{}", text)))
    return out


def _key(item: dict):
    for key in ("guid", "id", "action_type", "uuid"):
        if key in item:
            return item[key]
    raise AssertionError(f"no id in {item}")


def _concrete(http, template: str) -> str:
    """The template with each {} filled from the first item of the collection before it."""
    parts, path = template.strip("/").split("/"), ""
    for part in parts:
        if part == "{}":
            listing = http.get(path.strip("/")).json()
            assert isinstance(listing, list) and listing, f"nothing in /{path.strip('/')} to fill {template}"
            part = str(_key(listing[0]))
        path += "/" + part
    return path.strip("/")


@pytest.fixture(scope="module")
def prepared(mir, http) -> None:
    """Data in every collection: a finished mission with its action runs, a Modbus link, an I/O module, an
    error report."""
    missions = {m["name"]: m["guid"] for m in http.get("missions").json()}
    entry = http.post("mission_queue", json={"mission_id": missions["rmf_move"],
                                             "parameters": [{"id": "X", "value": 3.0}, {"id": "Y", "value": 6.0}]}).json()
    deadline = time.monotonic() + 30.0
    while http.get(f"mission_queue/{entry['id']}").json()["state"] != "Done":
        assert time.monotonic() < deadline
        time.sleep(0.1)
    assert http.post("modbus/missions", json={"coil_id": 1001, "mission_id": missions["rmf_move"], "name": "PLC move"}).status_code == 201
    assert http.post("log/error_reports", json={"description": "operator report"}).status_code == 201
    assert http.post("io_modules", json={"name": "Cart sensor", "address": "10.0.0.40", "type": "wise"}).status_code == 201


def test_every_served_get_answers_what_the_schema_says(mir, http, checker, prepared):
    gets = [t for m, t in served(mir) if m == "GET"]
    assert not {t for t in gets if t not in checker.paths} - NOT_IN_2_7_0
    failures = []
    for template in gets:
        if template in NOT_IN_2_7_0:
            continue
        try:
            checker.check("GET", template, http.get(_concrete(http, template)), 200)
        except AssertionError as failure:
            failures.append(f"GET {template}: {failure}")
    assert not failures, "\n".join(failures)
    status = http.get("status").json()
    assert status["mission_queue_id"] is None and status["user_prompt"] is None  # the nulls a robot sends


def _crud_calls(http) -> list[tuple[str, str, str, dict | None, int]]:
    """(method, template, path, body, status) for one call per served create, update and delete."""
    map_id = http.get("status").json()["map_id"]
    group = http.post("mission_groups", json={"name": "crud", "priority": 0, "feature": "default", "icon": ""})
    group_id = group.json()["guid"]
    mission = http.post("missions", json={"name": "crud_mission", "group_id": group_id}).json()["guid"]
    action = http.post(f"missions/{mission}/actions", json={"action_type": "wait", "priority": 1,
                                                            "parameters": [{"id": "time", "value": "00:00:01.000000"}]})
    action_id = action.json()["guid"]
    position = http.post("positions", json={"name": "crud_pos", "pos_x": 3.0, "pos_y": 3.0, "orientation": 90.0,
                                            "type_id": 0, "map_id": map_id}).json()["guid"]
    io_module = http.post("io_modules", json={"name": "crud_io", "address": "00:11:22:33:44:55", "type": "bluetooth"})
    io_id = io_module.json()["guid"]
    sound = http.post("sounds", json={"name": "crud_sound", "sound": "UklGRiQAAABXQVZF", "volume": 50}).json()["guid"]
    link = http.get("modbus/missions").json()[0]["guid"]
    report = http.get("log/error_reports").json()[0]["id"]
    entry = http.get("mission_queue").json()[0]["id"]
    setting = http.get("settings").json()[0]
    return [
        ("POST", "/mission_groups", "mission_groups", None, 201),
        ("PUT", "/mission_groups/{}", f"mission_groups/{group_id}", {"name": "crud renamed"}, 200),
        ("POST", "/missions", "missions", None, 201),
        ("PUT", "/missions/{}", f"missions/{mission}", {"description": "made by the test"}, 200),
        ("POST", "/missions/{}/actions", f"missions/{mission}/actions", None, 201),
        ("PUT", "/missions/{}/actions/{}", f"missions/{mission}/actions/{action_id}", {"priority": 2}, 200),
        ("DELETE", "/missions/{}/actions/{}", f"missions/{mission}/actions/{action_id}", None, 204),
        ("POST", "/positions", "positions", None, 201),
        ("PUT", "/positions/{}", f"positions/{position}", {"pos_x": 3.5, "orientation": -90.0}, 200),
        ("DELETE", "/positions/{}", f"positions/{position}", None, 204),
        ("PUT", "/registers/{}", "registers/7", {"value": 12, "label": "count"}, 200),
        ("POST", "/registers/{}", "registers/150", {"value": 0.25}, 201),
        ("PUT", "/settings/{}", f"settings/{setting['id']}", {"value": setting["value"]}, 200),
        ("POST", "/io_modules", "io_modules", None, 201),
        ("PUT", "/io_modules/{}", f"io_modules/{io_id}", {"name": "crud io renamed"}, 200),
        ("PUT", "/io_modules/{}/status", f"io_modules/{io_id}/status", {"port": 0, "on": True}, 200),
        ("DELETE", "/io_modules/{}", f"io_modules/{io_id}", None, 204),
        ("POST", "/sounds", "sounds", None, 201),
        ("PUT", "/sounds/{}", f"sounds/{sound}", {"volume": 80}, 200),
        ("DELETE", "/sounds/{}", f"sounds/{sound}", None, 204),
        ("PUT", "/status", "status", {"state_id": 4}, 200),
        ("POST", "/mission_queue", "mission_queue", None, 201),
        ("DELETE", "/mission_queue/{}", f"mission_queue/{entry}", None, 204),
        ("DELETE", "/mission_queue", "mission_queue", None, 204),
        ("POST", "/modbus/missions", "modbus/missions", None, 201),
        ("DELETE", "/modbus/missions/{}", f"modbus/missions/{link}", None, 204),
        ("POST", "/log/error_reports", "log/error_reports", None, 201),
        ("DELETE", "/log/error_reports/{}", f"log/error_reports/{report}", None, 204),
        ("DELETE", "/log/error_reports", "log/error_reports", None, 204),
        ("DELETE", "/missions/{}", f"missions/{mission}", None, 204),
        ("DELETE", "/mission_groups/{}", f"mission_groups/{group_id}", None, 204),
    ], {"/mission_groups": group, "/missions/{}/actions": action, "/io_modules": io_module}


def test_every_served_create_update_and_delete_answers_what_the_schema_says(mir, http, checker, prepared):
    calls, created = _crud_calls(http)
    failures = []

    def check(method, template, response, status):
        try:
            checker.check(method, template, response, status)
        except AssertionError as failure:
            failures.append(f"{method} {template}: {failure}")

    for template, response in created.items():  # the creates above were the POSTs of these routes
        check("POST", template, response, 201)
    missions = {m["name"]: m["guid"] for m in http.get("missions").json()}
    bodies = {"/missions": {"name": "crud_second", "group_id": http.get("mission_groups").json()[0]["guid"]},
              "/positions": {"name": "crud_pos2", "pos_x": 2.5, "pos_y": 2.5, "orientation": 0.0, "type_id": 0,
                             "map_id": http.get("status").json()["map_id"]},
              "/sounds": {"name": "crud_sound2", "sound": "UklGRiQAAABXQVZF"},
              "/mission_queue": {"mission_id": missions["Move"]},
              "/modbus/missions": {"coil_id": 1002, "mission_id": missions["rmf_move"], "name": "PLC move 2"},
              "/log/error_reports": {"description": "second report"}}
    for method, template, path, body, status in calls:
        if (method, template) in checker.checked:
            continue
        body = body if body is not None else bodies.get(template)
        check(method, template, http.request(method, path, json=body), status)
    assert not failures, "\n".join(failures)
    writes = {(m, t) for m, t in served(mir) if m != "GET"}
    assert writes - checker.checked == set(), "served writes the test does not call"


def test_docs_devices_lists_every_served_route_with_its_methods(mir):
    table = {}
    for line in (Path(__file__).resolve().parents[1] / "docs" / "devices.md").read_text().splitlines():
        row = re.match(r"\| `(/[^`]*)` \| ([A-Z, ]+) \|", line)
        if row:
            table[_template(row[1])] = set(row[2].replace(" ", "").split(","))
    routes: dict[str, set] = {}
    for method, template in served(mir):
        routes.setdefault(template, set()).add(method)
    assert table == routes


def test_every_served_route_answers_its_errors_as_the_schema_says(mir, http, spec, prepared):
    """The error answers of every served route against the schema's 404 and 400 entries: an id that does not
    exist in each parameterised path, and a body that is not a JSON object on each create and update."""
    checker, failures = Checker(spec), []
    for method, template in served(mir):
        if template in NOT_IN_2_7_0:
            continue
        calls = []
        if "{}" in template:
            missing = "registers/999" if template.startswith("/registers") else template.replace("{}", "no-such-id").strip("/")
            calls.append((missing, {} if method in ("PUT", "POST") else None, 404))
        if method in ("PUT", "POST"):
            calls.append((_concrete(http, template), [1, 2], 400))
        for path, body, status in calls:
            try:
                response = http.request(method, path, json=body)
                # The converted schema lists no 404 for any POST on a path with a parameter (201, 400, 409
                # only); a POST under a parent that does not exist (a mission, a register past 200) gets
                # 404 as the parent's GET does, its body checked against the schema's Error.
                if method == "POST" and status == 404:
                    assert "404" not in spec["paths"][checker.paths[template]]["post"]["responses"]
                    assert response.status_code == status, response.text
                    errors = list(OAS30Validator(_in_spec({"$ref": "#/components/schemas/Error"}),
                                                 registry=checker.registry).iter_errors(response.json()))
                    assert not errors and set(response.json()) == {"error_code", "error_human"}, errors
                    continue
                checker.check(method, template, response, status)
            except (AssertionError, KeyError) as failure:  # KeyError: the schema lists no such answer
                failures.append(f"{method} /{path} -> {status}: {failure!r}")
    print(f"{len(checker.checked)} served routes' error answers validated against the 2.7.0 schema")
    assert not failures, "\n".join(failures)


def test_the_drivers_payload_fixtures_are_what_the_schema_says(spec):
    """tests/fixtures/mir_payloads.json, on which test_mir_driver_payloads.py runs the host's driver, holds
    vendor-shaped answers: each one against the schema of its path, method and status."""
    checker, failures = Checker(spec), []
    fixtures = json.loads((Path(__file__).parent / "fixtures" / "mir_payloads.json").read_text())
    for key, answer in fixtures.items():
        if key.startswith("_"):
            continue
        method, resource = key.split(" ", 1)
        parts = resource.split("/")
        template = next(t for t in checker.paths if t.strip("/").split("/")[0] == parts[0]
                        and [p if s == "{}" else s for s, p in zip(t.strip("/").split("/"), parts)] == parts
                        and len(t.strip("/").split("/")) == len(parts) and method.lower() in spec["paths"][checker.paths[t]])
        body = answer["body"]
        response = httpx.Response(answer["status"], json=body) if body is not None else httpx.Response(answer["status"])
        try:
            checker.check(method, template, response, answer["status"])
        except (AssertionError, KeyError) as failure:
            failures.append(f"{key}: {failure!r}")
    print(f"{len(fixtures) - 1} driver fixtures validated against the 2.7.0 schema")
    assert not failures, "\n".join(failures)
