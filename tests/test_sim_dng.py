"""DNG writer: rawpy / LibRaw reads the raw data bit-exactly with the right CFA and levels."""

import numpy as np
import pytest
import rawpy

from btfrig.sim.dng import dng_bytes, read_dng_raw, write_dng


@pytest.mark.parametrize("bits", [12, 14])
def test_round_trip_is_bit_exact(tmp_path, bits):
    white = 2 ** bits - 1
    raw = np.random.default_rng(bits).integers(0, white + 1, (96, 128)).astype(np.uint16)
    raw[0, 0], raw[0, 1] = 0, white
    p = tmp_path / "shot.dng"
    write_dng(p, raw, black_level=256, white_level=white)
    assert np.array_equal(read_dng_raw(p), raw)
    with rawpy.imread(str(p)) as r:
        assert r.raw_pattern.tolist() == [[0, 1], [3, 2]] and r.color_desc == b"RGBG"
        assert list(r.black_level_per_channel) == [256] * 4 and r.white_level == white


def test_refuses_odd_sizes():
    with pytest.raises(ValueError, match="even"):
        dng_bytes(np.zeros((3, 4), np.uint16), black_level=0, white_level=4095)
