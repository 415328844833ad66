import numpy as np
import pytest

from btfrig.postprocess.planes import from_planes, to_planes


@pytest.mark.parametrize("shape", [(1, 1, 3), (1, 3), (5, 7, 3), (4, 6, 1), (2, 3, 5), (0, 3)])
def test_planes_round_trip(shape):
    a = np.random.default_rng(0).normal(size=shape)
    p = to_planes(a)
    assert p.shape == (shape[-1], int(np.prod(shape[:-1]))) and p.dtype == np.float32 and p.flags.c_contiguous
    np.testing.assert_array_equal(p, a.reshape(-1, shape[-1]).T.astype(np.float32))
    back = from_planes(p, shape)
    assert back.shape == shape and back.flags.c_contiguous and back.dtype == np.float32
    np.testing.assert_array_equal(back, a.astype(np.float32))


def test_to_planes_never_aliases_its_input():
    a = np.ones((1, 1, 3), np.float32)  # one texel: its planes are contiguous already
    to_planes(a)[:] = 7.0
    assert (a == 1.0).all()
