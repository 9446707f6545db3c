"""CRC-16/MCRF4XX, the frame checksum (SPEC.md, "CRC")."""

CRC_INIT = 0xFFFF


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()


def crc16(data: bytes, crc: int = CRC_INIT) -> int:
    """CRC-16/MCRF4XX (reflected poly 0x8408, init 0xFFFF, no final xor) of data, continuing from crc."""
    for byte in data:
        crc = (crc >> 8) ^ _TABLE[(crc ^ byte) & 0xFF]
    return crc
