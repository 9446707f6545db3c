"""Seed corpora for the fuzzers: every frame of the shared vectors, bare and COBS-framed."""
import json
from pathlib import Path

from ..cobs import cobs_encode

VECTORS = Path(__file__).parents[1] / "vectors"
FUZZ_KEY = bytes.fromhex(json.loads((VECTORS / "valid.json").read_text())["key_hex"])


def vector_frames() -> list[bytes]:
    frames = []
    for name in ("valid.json", "invalid.json"):
        for vector in json.loads((VECTORS / name).read_text())["vectors"]:
            frames.append(bytes.fromhex(vector["frame_hex"]))
            frames += [bytes.fromhex(h) for h in vector.get("accepted_before", [])]
    return sorted(set(frames))


def write_corpus(directory: Path, prefixes: tuple[bytes, ...] = (b"",)) -> int:
    """Writes the seeds, each after every prefix (a mode byte for the differential fuzzer); returns
    how many inputs the directory holds, with what earlier runs added."""
    directory.mkdir(parents=True, exist_ok=True)
    for p, prefix in enumerate(prefixes):
        for i, frame in enumerate(vector_frames()):
            (directory / f"seed-{p}-frame-{i:03d}").write_bytes(prefix + frame)
            (directory / f"seed-{p}-cobs-{i:03d}").write_bytes(prefix + b"\x00" + cobs_encode(frame) + b"\x00")
    return len(list(directory.iterdir()))
