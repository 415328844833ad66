"""Protocol 2.0 packets: CRC-16, byte stuffing, reassembly."""

import pytest

from btfrig.sim.servo_packet import INST, PacketReader, build_packet, crc16, stuff, unstuff


def test_crc_robotis_example():
    # ROBOTIS e-manual, Protocol 2.0: ping of id 1 is FF FF FD 00 01 03 00 01 19 4E
    assert crc16(bytes.fromhex("FFFFFD0001030001")) == 0x4E19
    assert build_packet(1, INST["ping"]) == bytes.fromhex("FFFFFD00010300011 94E".replace(" ", ""))


def test_crc_matches_dynamixel_sdk():
    from dynamixel_sdk import PacketHandler

    ph = PacketHandler(2.0)
    for data in (b"\xff\xff\xfd\x00\x01\x07\x00\x02\x84\x00\x04\x00", bytes(range(256))):
        assert crc16(data) == ph.updateCRC(0, list(data), len(data))


@pytest.mark.parametrize("payload, stuffed", [
    (b"\x03\x74\x00\xff\xff\xfd\x00", b"\x03\x74\x00\xff\xff\xfd\xfd\x00"),
    (b"\xff\xff\xfd\xff\xff\xfd", b"\xff\xff\xfd\xfd\xff\xff\xfd\xfd"),
    (b"\xff\xfd\xfd", b"\xff\xfd\xfd"),  # no FF FF FD: untouched
])
def test_stuffing_round_trip(payload, stuffed):
    assert stuff(payload) == stuffed
    assert unstuff(stuffed) == payload


def test_stuffed_packet_length_and_parse():
    params = b"\x74\x00\xff\xff\xfd\x00"  # write goal position with the header sequence inside
    pkt = build_packet(2, INST["write"], params)
    assert pkt[5] | pkt[6] << 8 == 1 + len(params) + 1 + 2  # INST + params + stuffed FD + CRC
    (p,) = PacketReader().feed(pkt)
    assert (p.id, p.inst, p.params, p.crc_ok) == (2, INST["write"], params, True)


def test_reader_split_joined_junk_and_bad_crc():
    a, b = build_packet(1, INST["read"], b"\x84\x00\x04\x00"), build_packet(3, 0, b"\x01\x02", error=0x80)
    bad = bytearray(build_packet(4, INST["ping"]))
    bad[-1] ^= 0xFF
    stream = b"\x00\xff\x12" + a + b + bytes(bad)
    r = PacketReader()
    got = []
    for i in range(0, len(stream), 3):  # 3-byte chunks split everything
        got += r.feed(stream[i:i + 3])
    assert [(p.id, p.crc_ok) for p in got] == [(1, True), (3, True), (4, False)]
    assert got[1].error == 0x80 and got[1].params == b"\x80\x01\x02"
