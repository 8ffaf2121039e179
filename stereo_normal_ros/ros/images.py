# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Conversions between sensor_msgs/Image and numpy arrays.

`image_to_array` returns a read-only view of the message's buffer (no copy)
for every supported encoding, any row padding (``step``) and either byte
order of mono16; `image_to_gray` gives the single-channel 8-bit image the
matcher works on; `array_to_image` builds a message (optionally with row
padding or big-endian mono16, as some drivers send them). A message that
cannot be read raises `ImageFormatError`, whose ``reason`` is one of
`IMAGE_FORMAT_ERROR_REASONS`.
"""

import array
import types
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import Image
from std_msgs.msg import Header

__all__ = [
    'IMAGE_ENCODINGS',
    'IMAGE_FORMAT_ERROR_REASONS',
    'ImageFormatError',
    'array_to_image',
    'image_to_array',
    'image_to_gray',
]

#: Supported encodings: (channels, bytes per channel).
IMAGE_ENCODINGS = types.MappingProxyType({
    'mono8': (1, 1),
    'mono16': (1, 2),
    'bgr8': (3, 1),
    'rgb8': (3, 1),
    'bgra8': (4, 1),
})

#: Every value `ImageFormatError.reason` can take, with its meaning (stable
#: codes: the matcher counts dropped images by them).
IMAGE_FORMAT_ERROR_REASONS = types.MappingProxyType({
    'bad_encoding': 'the encoding is not one of mono8, mono16, bgr8, rgb8, bgra8',
    'empty_image': 'width or height is zero',
    'bad_step': 'step is shorter than width * bytes per pixel',
    'bad_data_size': 'len(data) differs from height * step',
})

_TO_GRAY = {'bgr8': cv2.COLOR_BGR2GRAY, 'rgb8': cv2.COLOR_RGB2GRAY,
            'bgra8': cv2.COLOR_BGRA2GRAY}
# Per frame, image_to_array runs between large OpenCV calls, with its Python
# paths out of the caches: the layouts and dtypes are looked up, not built.
_LAYOUTS = dict(IMAGE_ENCODINGS)
_UINT8 = np.dtype(np.uint8)
_UINT16 = {False: np.dtype('<u2'), True: np.dtype('>u2')}


class ImageFormatError(ValueError):
    """
    A sensor_msgs/Image that cannot be read.

    Attributes
    ----------
    reason : str
        A stable snake_case code, one of `IMAGE_FORMAT_ERROR_REASONS`.

    """

    def __init__(self, reason: str, message: str) -> None:
        if reason not in IMAGE_FORMAT_ERROR_REASONS:
            raise ValueError(f'unknown ImageFormatError reason {reason!r}')
        super().__init__(message)
        self.reason = reason


def image_to_array(msg: Any) -> np.ndarray:
    """
    Return the pixels of a sensor_msgs/Image as a read-only numpy view.

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        mono8, mono16 (either byte order, ``is_bigendian``), bgr8, rgb8 or
        bgra8; any ``step`` >= width * bytes per pixel (row padding is
        skipped by the view's row stride).

    Returns
    -------
    numpy.ndarray
        Shape (H, W) for mono encodings, (H, W, C) otherwise; dtype uint8, or
        uint16 in the message's byte order for mono16. It shares memory with
        ``msg.data`` (and keeps it alive); channel order as encoded.

    Raises
    ------
    ImageFormatError
        ``bad_encoding``, ``empty_image``, ``bad_step`` or ``bad_data_size``.

    """
    encoding = msg.encoding
    layout = _LAYOUTS.get(encoding)
    if layout is None:
        raise ImageFormatError(
            'bad_encoding', f'image encoding {encoding!r} is not supported (supported: '
            f'{", ".join(IMAGE_ENCODINGS)})')
    channels, depth = layout
    width, height, step = int(msg.width), int(msg.height), int(msg.step)
    if width == 0 or height == 0:
        raise ImageFormatError('empty_image', f'image is empty ({width}x{height})')
    row_bytes = width * channels * depth
    if step < row_bytes:
        raise ImageFormatError(
            'bad_step', f'step {step} < width {width} * {channels * depth} bytes per pixel '
            f'= {row_bytes} ({encoding}; short by {row_bytes - step} bytes)')
    data = msg.data
    size = len(data)
    if size != height * step:
        raise ImageFormatError(
            'bad_data_size', f'len(data) = {size} bytes but height {height} * step {step} '
            f'= {height * step} ({"too long" if size > height * step else "too short"} by '
            f'{abs(size - height * step)} bytes)')
    dtype = _UINT8 if depth == 1 else _UINT16[bool(msg.is_bigendian)]
    view: np.ndarray
    if channels == 1:
        view = np.ndarray((height, width), dtype, data, 0, (step, depth))
    else:
        view = np.ndarray((height, width, channels), dtype, data, 0,
                          (step, channels * depth, depth))
    if view.flags.writeable:       # a read-only buffer gives a read-only view already
        view.flags.writeable = False
    return view


def image_to_gray(msg: Any, mono16_bit_depth: int = 16) -> np.ndarray:
    """
    Return a sensor_msgs/Image as a single-channel uint8 array.

    mono8 comes back as the zero-copy view of `image_to_array`; colour
    images are converted with OpenCV's luminance weights; mono16 is scaled
    by ``2 ** (8 - mono16_bit_depth)`` (the significant bits of the sensor)
    and saturated.

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        The image (see `image_to_array`).
    mono16_bit_depth : int
        Significant bits of mono16 pixels (9..16; 12 for a 12-bit sensor).

    Returns
    -------
    numpy.ndarray, shape (H, W), uint8

    Raises
    ------
    ImageFormatError
        As `image_to_array`.
    ValueError
        If `mono16_bit_depth` is not in 9..16.

    """
    if not 9 <= int(mono16_bit_depth) <= 16:
        raise ValueError(f'mono16_bit_depth must be in 9..16, got {mono16_bit_depth!r}')
    pixels = image_to_array(msg)
    encoding = msg.encoding
    if encoding == 'mono8':
        return pixels
    if encoding == 'mono16':
        native = pixels if pixels.dtype.isnative else pixels.astype(np.uint16)
        return cv2.convertScaleAbs(native, alpha=2.0 ** (8 - int(mono16_bit_depth)))
    return cv2.cvtColor(pixels, _TO_GRAY[encoding])


def array_to_image(pixels: npt.ArrayLike, encoding: str, header: Any = None, *,
                   step: int | None = None, big_endian: bool = False) -> Image:
    """
    Build a sensor_msgs/Image from a numpy array.

    Parameters
    ----------
    pixels : array_like
        (H, W) for mono encodings, (H, W, C) otherwise; uint8, or uint16 for
        mono16.
    encoding : str
        One of `IMAGE_ENCODINGS`.
    header : std_msgs.msg.Header, optional
        Stamp and frame (copied).
    step : int, optional
        Row length in bytes (>= width * bytes per pixel); padding is zero.
    big_endian : bool
        Store mono16 pixels big-endian (``is_bigendian`` true).

    Returns
    -------
    sensor_msgs.msg.Image

    Raises
    ------
    ValueError
        On an unknown encoding, a shape or dtype that does not fit it, or a
        step that is too short.

    """
    if encoding not in IMAGE_ENCODINGS:
        raise ValueError(f'encoding must be one of {", ".join(IMAGE_ENCODINGS)}, got '
                         f'{encoding!r}')
    channels, depth = IMAGE_ENCODINGS[encoding]
    pixels = np.asarray(pixels)
    expected_dtype = np.uint8 if depth == 1 else np.uint16
    expected_ndim = 2 if channels == 1 else 3
    if pixels.ndim != expected_ndim or (channels > 1 and pixels.shape[2] != channels) \
            or pixels.dtype != expected_dtype:
        shape = '(H, W)' if channels == 1 else f'(H, W, {channels})'
        raise ValueError(f'{encoding} needs a {np.dtype(expected_dtype)} array of shape {shape}, '
                         f'got {pixels.dtype} with shape {pixels.shape}')
    height, width = pixels.shape[:2]
    row_bytes = width * channels * depth
    step = row_bytes if step is None else int(step)
    if step < row_bytes:
        raise ValueError(f'step {step} is shorter than a row ({row_bytes} bytes)')
    data = array.array('B', b'\0') * (height * step)
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, step) if height else None
    if rows is not None and row_bytes:
        order: Literal['>', '<'] = '>' if big_endian and depth == 2 else '<'
        packed = np.ascontiguousarray(pixels, dtype=np.dtype(expected_dtype).newbyteorder(order))
        rows[:, :row_bytes] = packed.reshape(height, -1).view(np.uint8)
    msg = Image(check_fields=True)
    if header is not None:
        msg.header = Header(frame_id=header.frame_id)
        msg.header.stamp.sec = header.stamp.sec
        msg.header.stamp.nanosec = header.stamp.nanosec
    msg.height = height
    msg.width = width
    msg.encoding = encoding
    msg.is_bigendian = bool(big_endian and depth == 2)
    msg.step = step
    msg.data = data
    return msg
