# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
sensor_msgs/CompressedImage (JPEG, PNG) decoded straight to the matcher's grey image.

No rclpy here. image_transport's ``compressed`` plugin writes a ``format``
string naming the original encoding and the codec (``bgr8; jpeg compressed
bgr8``, ``rgb8; jpeg compressed bgr8``, ``mono8; png compressed``,
``mono16; png compressed``; older writers just ``jpeg`` or ``png``):
:func:`compressed_codec` reads it. :func:`compressed_to_gray` checks that the
payload is a whole JPEG or PNG file and decodes it with OpenCV, to grey in
the decoder where it can (JPEG: only the luminance is decoded), 16-bit PNG
scaled by the sensor's significant bits as :func:`.images.image_to_gray` does.

A payload that is empty, cut short, not of its codec, or has a format of
another codec (``compressedDepth``, ``tiff`` ...) raises
:class:`CompressedImageError` (``reason`` ``bad_compressed_image``). A cut
JPEG needs the check: libjpeg pads a truncated file with grey and OpenCV
returns it without an error, so a JPEG must end with its EOI marker and a
PNG with its IEND chunk.
"""

from typing import Any

import cv2
import numpy as np

__all__ = ['COMPRESSED_REASON', 'CompressedImageError', 'compressed_codec',
           'compressed_to_gray']

#: The drop reason of every unreadable CompressedImage.
COMPRESSED_REASON = 'bad_compressed_image'

_JPEG_START, _JPEG_END = b'\xff\xd8', b'\xff\xd9'
_PNG_START = b'\x89PNG\r\n\x1a\n'
_PNG_END = b'\x00\x00\x00\x00IEND\xaeB`\x82'
_CODECS = ('jpeg', 'png')


class CompressedImageError(ValueError):
    """A CompressedImage that cannot be read; ``reason`` is :data:`COMPRESSED_REASON`."""

    reason = COMPRESSED_REASON


def compressed_codec(format_string: str) -> str:
    """
    Return the codec (``'jpeg'`` or ``'png'``) a CompressedImage ``format`` names.

    Raises
    ------
    CompressedImageError
        For any other format (``compressedDepth``, an unknown codec, empty).

    """
    text = format_string.strip().lower()
    if 'compresseddepth' in text:
        raise CompressedImageError(f'format {format_string!r} is a depth image '
                                   '(compressedDepth), not a camera image')
    # 'bgr8; jpeg compressed bgr8' -> 'jpeg'; 'png' -> 'png'.
    codec_part = text.split(';', 1)[1] if ';' in text else text
    words = codec_part.replace(',', ' ').split()
    codec = words[0] if words else ''
    codec = 'jpeg' if codec in ('jpg', 'jpeg') else codec
    if codec not in _CODECS:
        raise CompressedImageError(f'format {format_string!r} is not a JPEG or PNG image '
                                   '(supported: jpeg, png)')
    return codec


def compressed_to_gray(msg: Any, mono16_bit_depth: int = 16) -> np.ndarray:
    """
    Decode a CompressedImage to a single-channel uint8 image.

    Parameters
    ----------
    msg : sensor_msgs.msg.CompressedImage or cdr.CompressedImageView
        ``format`` and ``data`` (any buffer of bytes).
    mono16_bit_depth : int
        Significant bits of 16-bit PNG pixels (9..16).

    Returns
    -------
    numpy.ndarray, shape (H, W), uint8

    Raises
    ------
    CompressedImageError
        Empty, truncated or corrupt payload, or a format other than JPEG/PNG.

    """
    codec = compressed_codec(msg.format)
    payload = np.frombuffer(msg.data, dtype=np.uint8)
    size = payload.size
    if size == 0:
        raise CompressedImageError(f'the {codec} payload is empty')
    head = payload[:8].tobytes()
    if codec == 'jpeg':
        if not head.startswith(_JPEG_START):
            raise CompressedImageError(f'not a JPEG file (starts {head[:4].hex(" ")}, '
                                       f'{size} bytes)')
        if payload[-2:].tobytes() != _JPEG_END:
            raise CompressedImageError(f'the JPEG is cut short: no end-of-image marker '
                                       f'(FF D9) at the end of its {size} bytes')
        gray = cv2.imdecode(payload, cv2.IMREAD_GRAYSCALE)
    else:
        if head != _PNG_START:
            raise CompressedImageError(f'not a PNG file (starts {head[:4].hex(" ")}, '
                                       f'{size} bytes)')
        if payload[-12:].tobytes() != _PNG_END:
            raise CompressedImageError(f'the PNG is cut short: no IEND chunk at the end of '
                                       f'its {size} bytes')
        gray = cv2.imdecode(payload, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
    if gray is None or gray.size == 0:
        raise CompressedImageError(f'OpenCV cannot decode the {codec} payload ({size} bytes)')
    if gray.dtype == np.uint16:
        bits = int(mono16_bit_depth)
        if not 9 <= bits <= 16:
            raise ValueError(f'mono16_bit_depth must be in 9..16, got {mono16_bit_depth!r}')
        gray = cv2.convertScaleAbs(gray, alpha=2.0 ** (8 - bits))
    return gray
