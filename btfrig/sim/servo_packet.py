"""Dynamixel Protocol 2.0 packets: CRC-16, byte stuffing, building and parsing.

Packet layout (instruction and status)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS... | CRC_L CRC_H

``LEN`` counts INST, PARAMS (after stuffing) and the two CRC bytes. Status packets have
``INST = 0x55`` and an ERROR byte as the first parameter. Byte stuffing: inside INST..PARAMS,
every ``FF FF FD`` gets an extra ``FD`` so the header never appears in the payload. The CRC is
CRC-16 with polynomial 0x8005, initial value 0, no reflection, no final XOR, over everything
from the first header byte to the last parameter (stuffed).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "BROADCAST_ID", "HEADER", "INST", "Packet", "PacketReader", "build_packet", "crc16", "stuff", "unstuff",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE

#: Instruction codes (Protocol 2.0).
INST = {
    "ping": 0x01, "read": 0x02, "write": 0x03, "reg_write": 0x04, "action": 0x05, "factory_reset": 0x06,
    "reboot": 0x08, "clear": 0x10, "status": 0x55, "sync_read": 0x82, "sync_write": 0x83,
    "bulk_read": 0x92, "bulk_write": 0x93,
}


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x8005) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16 (poly 0x8005, init 0, no reflection) as used by Protocol 2.0.

    Examples
    --------
    The ROBOTIS e-manual's example, a ping of id 1 (``FF FF FD 00 01 03 00 01 19 4E``):

    >>> hex(crc16(bytes.fromhex("FFFFFD0001030001")))
    '0x4e19'
    """
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in ``payload`` (INST + PARAMS)."""
    out = bytearray()
    for b in payload:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    """Remove the ``FD`` that :func:`stuff` added after each ``FF FF FD``."""
    out = bytearray()
    i = 0
    while i < len(payload):
        b = payload[i]
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            if i + 1 < len(payload) and payload[i + 1] == 0xFD:
                i += 1  # the stuffed byte
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, inst: int, params: bytes = b"", *, error: int | None = None) -> bytes:
    """A complete packet (status packet when ``error`` is given: INST 0x55, ERROR first)."""
    if error is not None:
        inst, params = INST["status"], bytes([error & 0xFF]) + bytes(params)
    body = stuff(bytes([inst]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([dxl_id & 0xFF, length & 0xFF, length >> 8])
    crc = crc16(head + body)
    return head + body + bytes([crc & 0xFF, crc >> 8])


@dataclass(frozen=True)
class Packet:
    """A parsed packet: ``id``, ``inst``, unstuffed ``params``, ``crc_ok``, ``raw`` bytes."""

    id: int
    inst: int
    params: bytes
    crc_ok: bool
    raw: bytes

    @property
    def error(self) -> int:
        """ERROR byte of a status packet."""
        return self.params[0] if self.inst == INST["status"] and self.params else 0


class PacketReader:
    """Reassemble packets from a byte stream (chunks may split or join packets; junk is skipped)."""

    def __init__(self):
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Packet]:
        self._buf += data
        packets = []
        while True:
            start = self._buf.find(HEADER[:3])
            if start < 0:
                # keep a possible partial header at the end
                del self._buf[: max(0, len(self._buf) - 2)]
                return packets
            if start:
                del self._buf[:start]
            if len(self._buf) < 7:
                return packets
            if self._buf[3] != 0x00:  # not a header (e.g. FF FF FD FD)
                del self._buf[:1]
                continue
            length = self._buf[5] | (self._buf[6] << 8)
            total = 7 + length
            if length < 3 or length > 1024:
                del self._buf[:1]
                continue
            if len(self._buf) < total:
                return packets
            raw = bytes(self._buf[:total])
            del self._buf[:total]
            crc = raw[-2] | (raw[-1] << 8)
            body = unstuff(raw[7:-2])
            packets.append(Packet(id=raw[4], inst=body[0], params=body[1:], crc_ok=crc16(raw[:-2]) == crc,
                                  raw=raw))
