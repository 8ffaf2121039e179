# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""CompressedImage payloads decoded to grey; every unreadable kind refused by reason."""

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage
from stereo_normal_ros.ros.compressed import (
    compressed_codec, COMPRESSED_REASON, compressed_to_gray, CompressedImageError)

RNG = np.random.default_rng(3)
GRAY = cv2.GaussianBlur(RNG.integers(0, 256, (60, 80)).astype(np.uint8), (0, 0), 1.0)
BGR = cv2.merge([GRAY, np.flipud(GRAY), np.fliplr(GRAY)])


def _message(fmt, payload):
    return CompressedImage(format=fmt, data=bytes(payload))


def _encoded(ext, image, *args):
    ok, buffer = cv2.imencode(ext, image, list(args))
    assert ok
    return buffer.tobytes()


@pytest.mark.parametrize('fmt, codec', [
    ('jpeg', 'jpeg'), ('png', 'png'), ('bgr8; jpeg compressed bgr8', 'jpeg'),
    ('rgb8; jpeg compressed bgr8', 'jpeg'), ('mono8; png compressed', 'png'),
    ('mono16; png compressed', 'png'), ('JPG', 'jpeg')])
def test_the_compressed_plugins_format_strings_are_read(fmt, codec):
    assert compressed_codec(fmt) == codec


@pytest.mark.parametrize('fmt', ['', 'tiff', '16UC1; compressedDepth png', 'bgr8; webp'])
def test_other_formats_are_refused(fmt):
    with pytest.raises(CompressedImageError):
        compressed_codec(fmt)


def test_png_decodes_exactly_and_jpeg_closely_to_the_grey_image():
    np.testing.assert_array_equal(
        compressed_to_gray(_message('mono8; png compressed', _encoded('.png', GRAY))), GRAY)
    colour = compressed_to_gray(_message('bgr8; png compressed bgr8', _encoded('.png', BGR)))
    assert np.abs(colour.astype(int) - cv2.cvtColor(BGR, cv2.COLOR_BGR2GRAY)).max() <= 1
    jpeg = compressed_to_gray(_message('bgr8; jpeg compressed bgr8',
                                       _encoded('.jpg', BGR, cv2.IMWRITE_JPEG_QUALITY, 90)))
    assert jpeg.shape == GRAY.shape and jpeg.dtype == np.uint8
    assert np.abs(jpeg.astype(int) - cv2.cvtColor(BGR, cv2.COLOR_BGR2GRAY)).mean() < 4


def test_16_bit_png_is_scaled_by_the_significant_bits():
    twelve = (GRAY.astype(np.uint16) << 4)
    msg = _message('mono16; png compressed', _encoded('.png', twelve))
    np.testing.assert_array_equal(compressed_to_gray(msg, 12), GRAY)
    assert np.abs(compressed_to_gray(msg, 16) - GRAY / 16.0).max() <= 0.5


def bad_payloads():
    """Return {kind: CompressedImage} of every unreadable kind."""
    jpeg = _encoded('.jpg', GRAY, cv2.IMWRITE_JPEG_QUALITY, 90)
    png = _encoded('.png', GRAY)
    corrupt = bytearray(png)
    corrupt[40:60] = bytes(20)
    return {'empty': _message('jpeg', b''),
            'truncated jpeg': _message('mono8; jpeg compressed mono8', jpeg[:len(jpeg) // 2]),
            'truncated png': _message('png', png[:-20]),
            'corrupt png': _message('png', corrupt),
            'not an image': _message('jpeg', b'\xff\xd8' + bytes(100) + b'\xff\xd9'),
            'png called jpeg': _message('jpeg', png),
            'unknown format': _message('bgr8; webp compressed bgr8', jpeg),
            'depth': _message('16UC1; compressedDepth png', png)}


@pytest.mark.parametrize('kind', list(bad_payloads()))
def test_every_unreadable_payload_raises_with_the_reason(kind):
    with pytest.raises(CompressedImageError) as error:
        compressed_to_gray(bad_payloads()[kind])
    assert error.value.reason == COMPRESSED_REASON


def test_a_truncated_jpeg_opencv_would_accept_is_refused():
    jpeg = _encoded('.jpg', GRAY, cv2.IMWRITE_JPEG_QUALITY, 90)
    # What the check is for: OpenCV pads it with grey and says nothing.
    assert cv2.imdecode(np.frombuffer(jpeg[:len(jpeg) * 2 // 3], np.uint8),
                        cv2.IMREAD_GRAYSCALE) is not None
    with pytest.raises(CompressedImageError, match='cut short'):
        compressed_to_gray(_message('jpeg', jpeg[:len(jpeg) * 2 // 3]))
