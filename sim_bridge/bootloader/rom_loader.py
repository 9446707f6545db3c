"""The ESP8266's serial loader as esptool talks to it (docs: esptool's "Serial Protocol"): the ROM
loader, and the flasher stub once esptool has uploaded it to RAM and started it. The stub's code is
not run: after a RAM download whose MEM_END says "execute", the loader answers as the running stub
does (OHAI, then the stub's commands and its error codes).

Packets are SLIP frames (0xC0 ends, 0xDB escapes). A command is direction 0x00, opcode, u16 size,
u32 checksum (XOR of the data to write, seeded 0xEF; FLASH_DATA, MEM_DATA, FLASH_DEFL_DATA only),
data. A response is 0x01, the opcode, u16 size, u32 value (READ_REG's result), data ending in two
status bytes: the ROM answers (1, error), the stub (error, 0) on failure, (0, 0) on success.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from floorloop.sim_bridge.bootloader.flash_chip import SECTOR_SIZE, FlashChip, FlashError

SLIP_END, SLIP_ESC, SLIP_ESC_END, SLIP_ESC_ESC = 0xC0, 0xDB, 0xDC, 0xDD
CHECKSUM_SEED = 0xEF
SYNC_PAYLOAD = b"\x07\x07\x12\x20" + b"\x55" * 32
SYNC_ROM_VALUE = 0x20120707  # the ROM's SYNC answers carry a non-zero value, the stub's 0

FLASH_BEGIN, FLASH_DATA, FLASH_END = 0x02, 0x03, 0x04
MEM_BEGIN, MEM_END, MEM_DATA = 0x05, 0x06, 0x07
SYNC, WRITE_REG, READ_REG = 0x08, 0x09, 0x0A
SPI_SET_PARAMS, SPI_ATTACH, CHANGE_BAUDRATE = 0x0B, 0x0D, 0x0F
FLASH_DEFL_BEGIN, FLASH_DEFL_DATA, FLASH_DEFL_END, SPI_FLASH_MD5 = 0x10, 0x11, 0x12, 0x13
ERASE_FLASH, ERASE_REGION, READ_FLASH, RUN_USER_CODE = 0xD0, 0xD1, 0xD2, 0xD3
ROM_COMMANDS = {FLASH_BEGIN, FLASH_DATA, FLASH_END, MEM_BEGIN, MEM_END, MEM_DATA, SYNC, WRITE_REG, READ_REG}

# ROM errors (sent as status 1, error), stub errors (sent as status error, 0)
ROM_INVALID_MESSAGE, ROM_CHECKSUM_ERROR, ROM_INVALID_PARAMETER = 0x05, 0x07, 0x01
STUB_BAD_DATA_LEN, STUB_BAD_CHECKSUM, STUB_INVALID_COMMAND = 0xC0, 0xC1, 0xC3
STUB_FAILED_SPI_OP, STUB_NOT_IN_FLASH_MODE, STUB_INFLATE_ERROR, STUB_TOO_MUCH_DATA = 0xC4, 0xC6, 0xC7, 0xC9

# Registers esptool reads: the chip magic, the eFuse words holding the MAC, the UART divider, SPI.
CHIP_MAGIC_ADDRESS, CHIP_MAGIC = 0x40001000, 0xFFF0C101
EFUSE_ADDRESSES = (0x3FF00050, 0x3FF00054, 0x3FF00058, 0x3FF0005C)
UART_CLKDIV_ADDRESS = 0x60000014
APB_CLOCK_HZ = 52_000_000  # 26 MHz crystal; esptool divides by two and reads 26 MHz
SPI_BASE = 0x60000200
SPI_CMD, SPI_USR2, SPI_W0 = SPI_BASE, SPI_BASE + 0x24, SPI_BASE + 0x40
SPI_CMD_USR = 1 << 18
SPI_RDID = 0x9F


def slip_encode(packet: bytes) -> bytes:
    return bytes([SLIP_END]) + packet.replace(b"\xdb", b"\xdb\xdd").replace(b"\xc0", b"\xdb\xdc") + bytes([SLIP_END])


class SlipDecoder:
    """Bytes in, whole packets out; a bad escape drops the packet it is in."""

    def __init__(self):
        self._packet: bytearray | None = None
        self._escaped = False

    def feed(self, data: bytes) -> list[bytes]:
        packets = []
        for byte in data:
            if byte == SLIP_END:
                if self._packet:
                    packets.append(bytes(self._packet))
                self._packet, self._escaped = bytearray(), False
            elif self._packet is None:
                continue  # noise between packets
            elif self._escaped:
                self._escaped = False
                if byte not in (SLIP_ESC_END, SLIP_ESC_ESC):
                    self._packet = None
                    continue
                self._packet.append(SLIP_END if byte == SLIP_ESC_END else SLIP_ESC)
            elif byte == SLIP_ESC:
                self._escaped = True
            else:
                self._packet.append(byte)
        return packets


def checksum(data: bytes) -> int:
    value = CHECKSUM_SEED
    for byte in data:
        value ^= byte
    return value


@dataclass
class _Download:
    """A FLASH_BEGIN / FLASH_DEFL_BEGIN in progress: where the next bytes go and how many may come."""
    offset: int
    end: int
    next_seq: int = 0
    inflater: object | None = None  # zlib decompressobj for a compressed download


class LoaderError(Exception):
    def __init__(self, code: int):
        self.code = code


class Esp8266Loader:
    """One chip's loader. handle() takes a decoded packet and returns the packets to send back;
    afterwards new_baud (a CHANGE_BAUDRATE was answered) and exit_to_firmware (leave bootloader mode)
    tell the serial side what to do."""

    def __init__(self, flash: FlashChip, mac: bytes):
        if len(mac) != 6 or mac[:3] != b"\x18\xfe\x34":
            raise ValueError("an ESP8266's MAC starts with Espressif's OUI 18:FE:34 here")
        self.flash = flash
        self.baud = 115200
        mac0, mac1 = mac[5] << 24, (mac[3] << 8) | mac[4]
        self.registers: dict[int, int] = dict(zip(EFUSE_ADDRESSES, (mac0, mac1, 0, 0)))
        self.registers[CHIP_MAGIC_ADDRESS] = CHIP_MAGIC
        self.reset()

    def reset(self) -> None:
        """The ROM loader, as after a reset with GPIO0 low."""
        self.stub = False
        self.new_baud: int | None = None
        self.exit_to_firmware = False
        self._download: _Download | None = None
        self._ram_download = False
        self.corrupt_blocks = 0  # a fault: a byte flipped in each of the next this many data blocks

    def handle(self, packet: bytes) -> list[bytes]:
        if len(packet) < 8 or packet[0] != 0x00:
            return []  # not a command (a READ_FLASH acknowledgement, or noise)
        _, op, size, check = struct.unpack_from("<BBHI", packet)
        data = packet[8:8 + size]
        if self.corrupt_blocks and op in (FLASH_DATA, FLASH_DEFL_DATA) and len(data) > 16:
            self.corrupt_blocks -= 1
            data = data[:16] + bytes([data[16] ^ 0x20]) + data[17:]
        if op == SYNC:
            if data != SYNC_PAYLOAD:
                return [self._error(op, ROM_INVALID_MESSAGE)]
            value = 0 if self.stub else SYNC_ROM_VALUE
            return [self._response(op, value)] * (1 if self.stub else 8)
        if op not in ROM_COMMANDS and not self.stub:
            return [self._error(op, ROM_INVALID_MESSAGE)]
        try:
            value, payload, extra = self._command(op, data, check)
        except LoaderError as error:
            return [self._error(op, error.code)]
        except (struct.error, FlashError):
            return [self._error(op, STUB_BAD_DATA_LEN if self.stub else ROM_INVALID_PARAMETER)]
        if op == RUN_USER_CODE:
            return []  # the stub jumps to the application without answering
        return [self._response(op, value, payload), *extra]

    def _response(self, op: int, value: int = 0, payload: bytes = b"") -> bytes:
        body = payload + b"\x00\x00"
        return struct.pack("<BBHI", 0x01, op, len(body), value) + body

    def _error(self, op: int, code: int) -> bytes:
        status = bytes([code, 0]) if self.stub else bytes([1, code])
        return struct.pack("<BBHI", 0x01, op, 2, 0) + status

    def _command(self, op: int, data: bytes, check: int) -> tuple[int, bytes, list[bytes]]:
        words = lambda n: struct.unpack_from(f"<{n}I", data)  # noqa: E731
        if op == READ_REG:
            (address,) = words(1)
            return self._read_register(address), b"", []
        if op == WRITE_REG:
            address, value, mask, _ = words(4)
            old = self.registers.get(address, 0)
            self._write_register(address, (old & ~mask) | (value & mask))
            return 0, b"", []
        if op in (MEM_BEGIN, FLASH_BEGIN, FLASH_DEFL_BEGIN):
            size, blocks, block_size, offset = words(4)
            if op == MEM_BEGIN:
                self._ram_download = True
            else:  # uncompressed blocks come padded to the block size (with 0xFF, which programs nothing)
                end = offset + (size if op == FLASH_DEFL_BEGIN else max(size, blocks * block_size))
                self.flash.erase(offset, end - offset)
                self._download = _Download(offset, end,
                                           inflater=zlib.decompressobj() if op == FLASH_DEFL_BEGIN else None)
            return 0, b"", []
        if op in (MEM_DATA, FLASH_DATA, FLASH_DEFL_DATA):
            return self._data(op, data, check)
        if op == MEM_END:
            execute, entry = words(2)
            if execute == 0 and self._ram_download and entry != 0:
                self.stub = True  # the stub starts and greets
                return 0, b"", [b"OHAI"]
            return 0, b"", []
        if op in (FLASH_END, FLASH_DEFL_END):
            (stay,) = words(1) if data else (1,)
            self._download = None
            if not stay:
                self.reset()  # reboot: GPIO0 is still low, back to the ROM loader
            elif not self.stub:
                self.exit_to_firmware = True  # the ROM's "run user code"
            return 0, b"", []
        return self._stub_command(op, data, words)

    def _stub_command(self, op: int, data: bytes, words) -> tuple[int, bytes, list[bytes]]:
        if op in (SPI_ATTACH, SPI_SET_PARAMS):
            return 0, b"", []
        if op == CHANGE_BAUDRATE:
            self.new_baud, _ = words(2)
            return 0, b"", []
        if op == SPI_FLASH_MD5:
            offset, length, _, _ = words(4)
            return 0, self.flash.md5(offset, length), []
        if op == ERASE_FLASH:
            self.flash.erase(0, self.flash.size)
            return 0, b"", []
        if op == ERASE_REGION:
            offset, length = words(2)
            if offset % SECTOR_SIZE or length % SECTOR_SIZE:
                raise LoaderError(STUB_BAD_DATA_LEN)
            self.flash.erase(offset, length)
            return 0, b"", []
        if op == READ_FLASH:
            offset, length, block, _ = words(4)
            if block == 0:
                raise LoaderError(STUB_BAD_DATA_LEN)
            content = self.flash.read(offset, length)
            blocks = [content[at:at + block] for at in range(0, length, block)]
            return 0, b"", [*blocks, self.flash.md5(offset, length)]
        if op == RUN_USER_CODE:
            self.exit_to_firmware = True
            return 0, b"", []
        raise LoaderError(STUB_INVALID_COMMAND)

    def _data(self, op: int, data: bytes, check: int) -> tuple[int, bytes, list[bytes]]:
        length, seq, _, _ = struct.unpack_from("<4I", data)
        block = data[16:]
        if len(block) != length:
            raise LoaderError(STUB_BAD_DATA_LEN if self.stub else ROM_INVALID_MESSAGE)
        if checksum(block) != check & 0xFF:
            raise LoaderError(STUB_BAD_CHECKSUM if self.stub else ROM_CHECKSUM_ERROR)
        if op == MEM_DATA:
            return 0, b"", []  # RAM content is not kept: the stub is not run
        download = self._download
        if download is None or (op == FLASH_DEFL_DATA) != (download.inflater is not None):
            raise LoaderError(STUB_NOT_IN_FLASH_MODE if self.stub else ROM_INVALID_MESSAGE)
        if seq != download.next_seq:
            raise LoaderError(STUB_BAD_DATA_LEN if self.stub else ROM_INVALID_PARAMETER)
        if download.inflater is not None:
            try:
                block = download.inflater.decompress(block)
            except zlib.error:
                raise LoaderError(STUB_INFLATE_ERROR) from None
        if download.offset + len(block) > download.end:
            raise LoaderError(STUB_TOO_MUCH_DATA)
        self.flash.program(download.offset, block)
        download.offset += len(block)
        download.next_seq += 1
        return 0, b"", []

    def _read_register(self, address: int) -> int:
        if address == UART_CLKDIV_ADDRESS:
            return APB_CLOCK_HZ // self.baud
        return self.registers.get(address, 0)

    def _write_register(self, address: int, value: int) -> None:
        if address == SPI_CMD and value & SPI_CMD_USR:
            command = self.registers.get(SPI_USR2, 0) & 0xFF
            self.registers[SPI_W0] = self.flash.jedec_id if command == SPI_RDID else 0
            value &= ~SPI_CMD_USR  # done at once
        self.registers[address] = value
