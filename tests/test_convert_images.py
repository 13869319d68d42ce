"""sensor_msgs/Image of every supported encoding, padded rows and both byte orders, to RGB."""

from __future__ import annotations

import io
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from gsf_data.convert.errors import ConversionError
from gsf_data.convert.images import RAW_ENCODINGS, raw_image

RGB = np.random.default_rng(0).integers(0, 256, size=(5, 7, 3)).astype(np.uint8)


def _message(encoding: str, big_endian: bool, pad: int) -> SimpleNamespace:
    """An Image holding RGB in `encoding` (grey encodings: its red channel), rows padded."""
    channels, code, order = RAW_ENCODINGS[encoding]
    dtype = np.dtype(code).newbyteorder(">" if big_endian else "<")
    wide = RGB.astype(np.float64) * (257 if dtype.itemsize == 2 else 1)  # 8 -> 16 bits
    planes = wide[:, :, :1] if channels == 1 else wide[:, :, list(order)]  # order: its own inverse
    if channels == 4:
        planes = np.concatenate([planes, np.full((*RGB.shape[:2], 1), 255.0)], axis=2)
    rows = planes.astype(dtype).reshape(RGB.shape[0], -1).view(np.uint8)
    padded = np.zeros((rows.shape[0], rows.shape[1] + pad), np.uint8)
    padded[:, : rows.shape[1]] = rows
    return SimpleNamespace(
        encoding=encoding,
        width=RGB.shape[1],
        height=RGB.shape[0],
        step=padded.shape[1],
        is_bigendian=big_endian,
        data=padded.tobytes(),
    )


@pytest.mark.parametrize("encoding", sorted(RAW_ENCODINGS))
@pytest.mark.parametrize("big_endian", [False, True])
def test_every_encoding_decodes_to_its_rgb(encoding: str, big_endian: bool) -> None:
    image = raw_image(_message(encoding, big_endian, pad=3), "t")
    assert (image.encoding, image.width, image.height) == ("png", 7, 5)
    pixels = np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB")).astype(int)
    channels = RAW_ENCODINGS[encoding][0]
    expected = RGB if channels > 1 else np.repeat(RGB[:, :, :1], 3, axis=2)
    if RAW_ENCODINGS[encoding][1] == "u1":
        np.testing.assert_array_equal(pixels, expected)
    else:  # wider types are scaled by the image's own maximum
        scaled = expected * (255.0 / expected.max())
        assert np.abs(pixels - scaled).max() <= 1.0


def test_unknown_encoding_and_short_data_are_clear_errors() -> None:
    with pytest.raises(ConversionError, match="t: Image encoding 'yuv422'; expected one of"):
        raw_image(
            SimpleNamespace(**{**vars(_message("rgb8", False, 0)), "encoding": "yuv422"}), "t"
        )
    short = _message("rgb8", False, 0)
    short.data = short.data[:-1]
    with pytest.raises(ConversionError, match="t: Image 7x5 rgb8 with step 21 needs 105 bytes"):
        raw_image(short, "t")
