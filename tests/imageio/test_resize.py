"""usdmat.imageio.resize: OpenImageIO resizing of arrays, with the caller's error class."""

from __future__ import annotations

import numpy as np
import pytest

from usdmat.errors import ExportError, InputError
from usdmat.imageio.resize import resize_array


def test_resize_array_keeps_a_constant_and_the_shape():
    img = np.full((40, 30, 3), 0.25, np.float32)
    out = resize_array(img, (20, 15), filtername="triangle")
    assert out.shape == (20, 15, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out, 0.25, atol=1e-6)
    grey = resize_array(img[..., 0], (10, 10), filtername="box")
    assert grey.shape == (10, 10)
    same = resize_array(img, (40, 30), filtername="triangle")
    assert same is not img and np.array_equal(same, img)


def test_resize_array_raises_the_callers_error_class():
    with pytest.raises(ExportError):
        resize_array(np.zeros((2, 2, 2, 2), np.float32), (1, 1), filtername="box", error=ExportError)
    with pytest.raises(InputError):
        resize_array(np.zeros((2, 2, 2, 2), np.float32), (1, 1), filtername="box")
