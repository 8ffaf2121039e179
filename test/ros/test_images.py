# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""sensor_msgs/Image <-> numpy: every encoding, row padding, byte order, and bad images."""

import cv2
import numpy as np
import pytest
from stereo_normal_ros.ros.images import (
    array_to_image, IMAGE_ENCODINGS, IMAGE_FORMAT_ERROR_REASONS, image_to_array,
    image_to_gray, ImageFormatError)

RNG = np.random.default_rng(0)


def _pixels(encoding, height=5, width=7):
    channels, depth = IMAGE_ENCODINGS[encoding]
    shape = (height, width) if channels == 1 else (height, width, channels)
    dtype = np.uint8 if depth == 1 else np.uint16
    return RNG.integers(0, np.iinfo(dtype).max, shape, endpoint=True).astype(dtype)


@pytest.mark.parametrize('encoding', list(IMAGE_ENCODINGS))
@pytest.mark.parametrize('padding', [0, 3, 64])
def test_round_trip_is_a_zero_copy_view_with_any_padding(encoding, padding):
    pixels = _pixels(encoding)
    channels, depth = IMAGE_ENCODINGS[encoding]
    msg = array_to_image(pixels, encoding, step=7 * channels * depth + padding)
    view = image_to_array(msg)
    np.testing.assert_array_equal(view, pixels)
    assert np.shares_memory(view, np.frombuffer(msg.data, dtype=np.uint8))
    assert not view.flags.writeable
    assert view.strides[0] == msg.step


@pytest.mark.parametrize('padding', [0, 2])
def test_big_endian_mono16_reads_the_same_values(padding):
    pixels = _pixels('mono16')
    big = array_to_image(pixels, 'mono16', step=14 + padding, big_endian=True)
    little = array_to_image(pixels, 'mono16')
    assert big.is_bigendian and not little.is_bigendian
    assert bytes(big.data)[:2] == pixels[0, :1].astype('>u2').tobytes()
    np.testing.assert_array_equal(image_to_array(big), pixels)
    np.testing.assert_array_equal(image_to_gray(big), image_to_gray(little))


def test_gray_conversions():
    rgb = _pixels('rgb8', 6, 9)
    expected = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(image_to_gray(array_to_image(rgb, 'rgb8', step=40)), expected)
    np.testing.assert_array_equal(
        image_to_gray(array_to_image(rgb[..., ::-1].copy(), 'bgr8')), expected)
    bgra = np.dstack([rgb[..., ::-1], np.full(rgb.shape[:2], 7, np.uint8)])
    np.testing.assert_array_equal(image_to_gray(array_to_image(bgra, 'bgra8')), expected)
    mono = _pixels('mono8')
    msg = array_to_image(mono, 'mono8', step=9)
    gray = image_to_gray(msg)
    np.testing.assert_array_equal(gray, mono)
    assert np.shares_memory(gray, np.frombuffer(msg.data, dtype=np.uint8))
    # mono16: the significant bits are scaled to 8 (12-bit sensor: / 16).
    deep = np.array([[0, 16, 4095, 65535]], dtype=np.uint16)
    np.testing.assert_array_equal(image_to_gray(array_to_image(deep, 'mono16'), 12),
                                  [[0, 1, 255, 255]])
    np.testing.assert_array_equal(image_to_gray(array_to_image(deep, 'mono16')),
                                  [[0, 0, 16, 255]])
    with pytest.raises(ValueError, match='mono16_bit_depth must be in 9..16'):
        image_to_gray(msg, 8)


def _bad(reason, change):
    msg = array_to_image(_pixels('bgr8'), 'bgr8')
    change(msg)
    with pytest.raises(ImageFormatError) as info:
        image_to_array(msg)
    assert info.value.reason == reason
    return str(info.value)


def test_bad_images_raise_with_a_reason():
    assert 'encoding' in _bad('bad_encoding', lambda m: setattr(m, 'encoding', 'yuv422'))
    text = _bad('bad_encoding', lambda m: setattr(m, 'encoding', '32FC1'))
    assert "'32FC1' is not supported" in text
    assert 'short by 1 bytes' in _bad('bad_step', lambda m: setattr(m, 'step', m.step - 1))
    assert 'empty (0x5)' in _bad('empty_image', lambda m: setattr(m, 'width', 0))
    assert 'too short by 3 bytes' in _bad(
        'bad_data_size', lambda m: setattr(m, 'data', bytes(m.data)[:-3]))
    assert set(IMAGE_FORMAT_ERROR_REASONS) == {'bad_encoding', 'empty_image', 'bad_step',
                                               'bad_data_size'}
    with pytest.raises(ValueError, match='unknown ImageFormatError reason'):
        ImageFormatError('nope', 'x')


def test_array_to_image_rejects_what_does_not_fit_the_encoding():
    with pytest.raises(ValueError, match='bgr8 needs a uint8 array of shape'):
        array_to_image(np.zeros((4, 4), np.uint8), 'bgr8')
    with pytest.raises(ValueError, match='mono16 needs a uint16'):
        array_to_image(np.zeros((4, 4), np.uint8), 'mono16')
    with pytest.raises(ValueError, match='encoding must be one of'):
        array_to_image(np.zeros((4, 4), np.uint8), 'mono12')
    with pytest.raises(ValueError, match='step 3 is shorter than a row'):
        array_to_image(np.zeros((4, 4), np.uint8), 'mono8', step=3)


@pytest.mark.parametrize('encoding', list(IMAGE_ENCODINGS))
@pytest.mark.parametrize('buffer', [bytes, bytearray, memoryview])
def test_the_view_is_read_only_over_any_buffer_and_reads_every_layout(encoding, buffer):
    # Serialized frames come as read-only memoryviews, typed messages as
    # array.array, other writers as bytearray: the view never writes through.
    pixels = _pixels(encoding, 4, 6)
    channels, depth = IMAGE_ENCODINGS[encoding]
    msg = array_to_image(pixels, encoding, step=6 * channels * depth + 5)

    class Frame:
        pass

    frame = Frame()
    for name in ('encoding', 'width', 'height', 'step', 'is_bigendian'):
        setattr(frame, name, getattr(msg, name))
    frame.data = buffer(bytes(msg.data)) if buffer is not memoryview \
        else memoryview(bytes(msg.data))
    view = image_to_array(frame)
    np.testing.assert_array_equal(view, pixels)
    assert view.dtype == pixels.dtype and view.shape == pixels.shape
    assert view.strides == ((msg.step,) + pixels.strides[1:])
    assert not view.flags.writeable
    with pytest.raises(ValueError):
        view[0, 0] = 1
    if buffer is bytearray:
        assert np.shares_memory(view, np.frombuffer(frame.data, np.uint8))
