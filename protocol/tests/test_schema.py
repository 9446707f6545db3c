"""The message table is the single source of truth: generated code, SPEC.md and the codecs agree with it."""
import re
from pathlib import Path

from floorloop.protocol import generate, schema
from floorloop.protocol.crc import crc16
from floorloop.protocol.messages import MESSAGES_BY_ID

SPEC = Path(__file__).parents[1] / "SPEC.md"


def test_generated_files_match_the_table():
    stale = [path.name for path, text in generate.outputs().items() if path.read_text() != text]
    assert not stale, f"regenerate with python -m floorloop.protocol.generate: {stale}"


def test_crc_check_value():
    assert crc16(b"123456789") == 0x6F91


def test_spec_crc_extra_table_matches_the_table():
    rows = dict((int(i), (name, int(extra))) for i, name, extra in
                re.findall(r"\|\s*(\d+)\s*\|\s*([A-Z_]+)\s*\|\s*(\d+)\s*\|", SPEC.read_text()))
    table = schema.load()
    assert {m.id: (m.name, m.crc_extra) for m in table.messages} == rows


def test_python_classes_follow_the_table():
    table = schema.load()
    assert sorted(MESSAGES_BY_ID) == sorted(m.id for m in table.messages)
    for m in table.messages:
        cls = MESSAGES_BY_ID[m.id]
        assert (cls.NAME, cls.CRC_EXTRA, cls.AUTH_REQUIRED) == (m.name, m.crc_extra, m.auth_required)
        assert (cls.fixed_size(), cls.max_size()) == (m.fixed_size, m.max_size)


def test_everything_that_moves_or_configures_needs_authentication():
    table = schema.load()
    for name in ("SET_WHEEL_SPEEDS", "SET_TWIST", "STOP", "ESTOP", "CLEAR_ESTOP", "GET_PARAM", "SET_PARAM"):
        assert next(m for m in table.messages if m.name == name).auth_required, name


def test_schema_seed_changes_with_scaling():
    """A peer that scales a field differently gets a different seed, so it rejects instead of misreading."""
    twist = next(m for m in schema.load().messages if m.name == "SET_TWIST")
    rescaled = schema.Message(twist.id, twist.name, twist.direction, twist.auth_required, twist.doc,
                              (schema.Field(**{**twist.fields[0].__dict__, "scale_exp": -3}),) + twist.fields[1:])
    assert rescaled.crc_extra != twist.crc_extra
