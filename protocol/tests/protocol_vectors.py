"""The shared test vectors (protocol/vectors/*.json), for the protocol tests."""
import json
from pathlib import Path

VECTORS = Path(__file__).parents[1] / "vectors"
TEST_KEY = bytes.fromhex(json.loads((VECTORS / "valid.json").read_text())["key_hex"])


def load_vectors(name: str) -> list[dict]:
    return json.loads((VECTORS / name).read_text())["vectors"]
