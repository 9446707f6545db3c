"""make demo's smoke demo passes: Python host codec and C++ robot codec agree over real UDP."""
from floorloop.tools.protocol_demo import main


def test_demo_round_trip_against_the_cpp_codec(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert out.count("[ok]") == 5 and "demo passed" in out
