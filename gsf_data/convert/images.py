"""sensor_msgs/Image and CompressedImage -> the PNG/JPEG bytes a gsf camera row stores.

JPEG and PNG payloads are kept as they are (no re-encoding) whenever Pillow reads them as
8-bit colour or grey; everything else is decoded to (H, W, 3) uint8 RGB and stored as PNG.
16-bit images (mono16, 16UC1, compressedDepth) keep their top 8 bits scaled to the image's
own range, so depth maps stay visible; the dataset's camera component is 8-bit RGB.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from gsf_data.convert.errors import ConversionError

# encoding -> (channels, numpy dtype, channel order to reach RGB)
RAW_ENCODINGS: dict[str, tuple[int, str, tuple[int, ...]]] = {
    "rgb8": (3, "u1", (0, 1, 2)),
    "bgr8": (3, "u1", (2, 1, 0)),
    "rgba8": (4, "u1", (0, 1, 2)),
    "bgra8": (4, "u1", (2, 1, 0)),
    "mono8": (1, "u1", (0, 0, 0)),
    "8uc1": (1, "u1", (0, 0, 0)),
    "mono16": (1, "u2", (0, 0, 0)),
    "16uc1": (1, "u2", (0, 0, 0)),
    "rgb16": (3, "u2", (0, 1, 2)),
    "bgr16": (3, "u2", (2, 1, 0)),
    "32fc1": (1, "f4", (0, 0, 0)),
}


@dataclass(frozen=True)
class EncodedImage:
    """data: PNG or JPEG bytes; encoding: "png" | "jpeg"; width, height: pixels."""

    data: bytes
    encoding: str
    width: int
    height: int


def to_8bit(pixels: np.ndarray) -> np.ndarray:
    """uint8 copy of an image array: 8-bit as is; wider types scaled by their finite maximum."""
    if pixels.dtype == np.uint8:
        return pixels
    values = pixels.astype(np.float64)
    finite = np.isfinite(values)
    top = float(values[finite].max()) if finite.any() else 0.0
    scaled = np.where(finite, values, 0.0) * (255.0 / top if top > 0 else 0.0)
    return np.clip(scaled, 0, 255).astype(np.uint8)


def encode_rgb(pixels: np.ndarray) -> EncodedImage:
    """PNG of an (H, W, 3) or (H, W) array of any numeric dtype."""
    from PIL import Image

    pixels = to_8bit(pixels)
    if pixels.ndim == 2:
        pixels = np.repeat(pixels[:, :, None], 3, axis=2)
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels), mode="RGB").save(buffer, format="PNG")
    return EncodedImage(buffer.getvalue(), "png", pixels.shape[1], pixels.shape[0])


def raw_image(message: object, where: str) -> EncodedImage:
    """PNG of a sensor_msgs/Image (encodings in RAW_ENCODINGS, either byte order)."""
    encoding = str(message.encoding).lower()  # type: ignore[attr-defined]
    if encoding not in RAW_ENCODINGS:
        raise ConversionError(
            f"{where}: Image encoding {encoding!r}; expected one of {sorted(RAW_ENCODINGS)}"
        )
    channels, code, order = RAW_ENCODINGS[encoding]
    width, height = int(message.width), int(message.height)  # type: ignore[attr-defined]
    step = int(message.step)  # type: ignore[attr-defined]
    dtype = np.dtype(code).newbyteorder(">" if message.is_bigendian else "<")  # type: ignore[attr-defined]
    row_bytes = width * channels * dtype.itemsize
    data = np.frombuffer(bytes(message.data), dtype=np.uint8)  # type: ignore[attr-defined]
    if width <= 0 or height <= 0 or step < row_bytes or len(data) < step * (height - 1) + row_bytes:
        raise ConversionError(
            f"{where}: Image {width}x{height} {encoding} with step {step} needs "
            f"{step * height} bytes; got {len(data)}"
        )
    rows = np.lib.stride_tricks.as_strided(data, (height, row_bytes), (step, 1))
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels)
    return encode_rgb(pixels[:, :, list(order)] if channels > 1 else pixels[:, :, 0])


def compressed_image(message: object, where: str) -> EncodedImage:
    """The bytes of a sensor_msgs/CompressedImage (jpeg, png, or "compressedDepth" png)."""
    from PIL import Image, UnidentifiedImageError

    data = bytes(message.data)  # type: ignore[attr-defined]
    fmt = str(message.format).lower()  # type: ignore[attr-defined]
    if "compresseddepth" in fmt:
        # compressed_depth_image_transport puts a 12-byte config header before the PNG
        start = data.find(b"\x89PNG")
        if start < 0:
            raise ConversionError(f"{where}: compressedDepth image without a PNG payload")
        data = data[start:]
    try:
        with Image.open(io.BytesIO(data)) as image:
            kind = (image.format or "").lower()
            if (
                kind in ("jpeg", "png")
                and image.mode in ("RGB", "L")
                and "compresseddepth" not in fmt
            ):
                return EncodedImage(
                    data if image.mode == "RGB" else encode_rgb(np.asarray(image)).data,
                    kind if image.mode == "RGB" else "png",
                    image.width,
                    image.height,
                )
            pixels = np.asarray(image)
    except (UnidentifiedImageError, OSError) as e:
        raise ConversionError(f"{where}: cannot decode CompressedImage ({fmt!r}): {e}") from None
    if pixels.ndim == 3 and pixels.shape[2] == 4:
        pixels = pixels[:, :, :3]
    return encode_rgb(pixels)
