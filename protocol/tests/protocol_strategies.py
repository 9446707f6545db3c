"""Hypothesis strategies for protocol messages, built from the generated field specs."""
from hypothesis import strategies as st

from floorloop.protocol.messages import MESSAGES_BY_ID

PRINTABLE = st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E))


def field_values(spec):
    """SI values that are exactly on the wire grid, so a round trip must reproduce them."""
    if spec.type == "char":
        return PRINTABLE.filter(lambda t: len(t) <= spec.raw_max)
    if spec.type == "f32":
        return st.floats(width=32, allow_nan=False, allow_infinity=False)
    if spec.scale_exp:  # SI floats convert back to the same step exactly below 2^50 steps
        raw = st.integers(max(spec.raw_min, -(1 << 50)), min(spec.raw_max, 1 << 50))
        return raw.map(lambda r: r / 10 ** -spec.scale_exp)
    return st.integers(spec.raw_min, spec.raw_max)


@st.composite
def messages(draw, classes=tuple(MESSAGES_BY_ID.values())):
    cls = draw(st.sampled_from(classes))
    return cls(*(draw(field_values(f)) for f in cls.FIELDS))


@st.composite
def signing(draw):
    """Either None (unsigned) or (key, link_id, timestamp)."""
    if draw(st.booleans()):
        return None
    return (draw(st.binary(min_size=32, max_size=32)), draw(st.integers(0, 255)),
            draw(st.integers(1, (1 << 48) - 1)))
