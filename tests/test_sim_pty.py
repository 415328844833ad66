"""PtyEndpoint: a simulated device behind a real pseudo-terminal."""

import time

import serial

from btfrig.sim.pty import PtyEndpoint


class Echo:
    def __init__(self):
        self.seen = b""

    def on_bytes(self, data, endpoint):
        self.seen += data
        if data.endswith(b"\n"):
            endpoint.send(self.seen.upper())
            endpoint.send_later(b"late\n", 0.05)
            self.seen = b""


def test_round_trip_late_reply_and_reopen():
    with PtyEndpoint(Echo(), name="echo") as ep:
        for _ in range(2):  # a driver may close and reopen the port
            with serial.Serial(ep.path, 115200, timeout=0.5) as ser:
                ser.write(b"hi\n")
                assert ser.readline() == b"HI\n"
                t0 = time.monotonic()
                assert ser.readline() == b"late\n"
                assert 0.03 < time.monotonic() - t0 < 0.4
                ser.write(b"\x00\xff\xfd raw bytes pass unchanged\n")
                assert ser.readline() == b"\x00\xff\xfd RAW BYTES PASS UNCHANGED\n"
                ser.readline()
    ep.close()  # idempotent
