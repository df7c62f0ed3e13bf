"""Raw image buffers (``sensor_msgs/Image`` layout) <-> numpy arrays.

The one place that knows how ``encoding``, ``width``, ``height``, ``step``,
``is_bigendian`` and the data bytes of an image message map to an array. The
ROS layer (real rclpy messages) and the recording reader (decoded MCAP
messages) both call it, so the rules live once. No ROS import: the fields are
passed as plain values.

Arrays follow numpy's ``(row, col[, channel])`` order, i.e. shape
``(height, width)`` or ``(height, width, channels)``; channel order is the
encoding's (``rgb8`` stays RGB). :func:`to_gray` and :func:`to_bgr` give the
forms OpenCV-based detection wants.

Encoding names are those of ROS's ``sensor_msgs/image_encodings.hpp``.

YUV encodings (what usb_cam, v4l2_camera and UVC cameras publish)
-----------------------------------------------------------------
* ``yuv422`` (alias ``uyvy``): packed 4:2:2, bytes ``U0 Y0 V0 Y1`` per pixel
  pair; ``yuv422_yuy2`` (alias ``yuyv``): ``Y0 U0 Y1 V0``. The array is
  ``(height, width, 2)`` uint8, OpenCV's layout for ``COLOR_YUV2*_UYVY`` /
  ``*_YUY2``; the width must be even.
* ``nv12`` / ``nv21``: semi-planar 4:2:0, a ``height x width`` Y plane then
  ``height / 2`` rows of interleaved ``U V`` (``nv12``) or ``V U`` (``nv21``)
  samples, every row ``step`` bytes. The array is ``(height * 3 // 2, width)``
  uint8 -- OpenCV's layout for ``COLOR_YUV2*_NV12`` / ``*_NV21``, and the one
  exception to "``shape[:2]`` is ``(height, width)``"; width and height must
  be even.

:func:`to_gray` of a YUV image is its Y (luma) plane exactly, as
``COLOR_YUV2GRAY_*`` gives; :func:`to_bgr` is OpenCV's conversion (BT.601).
An encoding that is not in :data:`ENCODINGS` raises
:class:`UnsupportedEncodingError`, distinct from a damaged message.

``sensor_msgs/CompressedImage`` payloads (JPEG, PNG, ...) are decoded by
:func:`decode_compressed` and :func:`compressed_to_gray`, for the node and for
recordings alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InvalidInputError

__all__ = [
    "UnsupportedEncodingError",
    "CompressedImageError",
    "compressed_to_gray",
    "decode_compressed",
    "EncodingInfo",
    "ENCODINGS",
    "encoding_info",
    "image_from_buffer",
    "image_to_buffer",
    "to_gray",
    "to_bgr",
    "yuv_from_bgr",
    "yuv_from_gray",
]


@dataclass(frozen=True)
class EncodingInfo:
    """What one ``encoding`` string means.

    Attributes
    ----------
    channels : int
        Values per pixel (1 for mono and Bayer mosaics).
    bytes_per_channel : int
        1 or 2 (8- or 16-bit unsigned).
    layout : str
        ``"mono"``, ``"rgb"``, ``"bgr"``, ``"rgba"``, ``"bgra"``, ``"bayer"``,
        ``"yuv422"`` (packed, 2 bytes per pixel), ``"yuv420sp"`` (semi-planar
        NV12/NV21: 1.5 bytes per pixel, ``channels`` is 1 and the array has
        ``height * 3 // 2`` rows), or ``"generic"`` for OpenCV-style
        ``8UC3``-like names whose channel meaning is unknown.
    bayer_pattern : str
        ``"rggb"``, ``"bggr"``, ``"gbrg"``, ``"grbg"`` (2x2 top-left block,
        row-major) for Bayer encodings, else ``""``.
    yuv_order : str
        ``"uyvy"``, ``"yuyv"``, ``"nv12"`` or ``"nv21"`` for YUV encodings, else ``""``.
    """

    channels: int
    bytes_per_channel: int
    layout: str
    bayer_pattern: str = ""
    yuv_order: str = ""

    @property
    def rows_per_image_row(self) -> float:
        """Buffer rows per image row: 1.5 for NV12/NV21 (the chroma plane follows the luma), else 1."""
        return 1.5 if self.layout == "yuv420sp" else 1.0

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.uint8 if self.bytes_per_channel == 1 else np.uint16)


def _build_table() -> dict[str, EncodingInfo]:
    table = {
        "mono8": EncodingInfo(1, 1, "mono"),
        "mono16": EncodingInfo(1, 2, "mono"),
        "rgb8": EncodingInfo(3, 1, "rgb"),
        "bgr8": EncodingInfo(3, 1, "bgr"),
        "rgba8": EncodingInfo(4, 1, "rgba"),
        "bgra8": EncodingInfo(4, 1, "bgra"),
        "rgb16": EncodingInfo(3, 2, "rgb"),
        "bgr16": EncodingInfo(3, 2, "bgr"),
        "rgba16": EncodingInfo(4, 2, "rgba"),
        "bgra16": EncodingInfo(4, 2, "bgra"),
    }
    for pattern in ("rggb", "bggr", "gbrg", "grbg"):
        table[f"bayer_{pattern}8"] = EncodingInfo(1, 1, "bayer", pattern)
        table[f"bayer_{pattern}16"] = EncodingInfo(1, 2, "bayer", pattern)
    # ROS names yuv422 = UYVY and yuv422_yuy2 = YUYV; newer sensor_msgs also spell them uyvy / yuyv.
    for name, order in (("yuv422", "uyvy"), ("uyvy", "uyvy"), ("yuv422_yuy2", "yuyv"), ("yuyv", "yuyv")):
        table[name] = EncodingInfo(2, 1, "yuv422", yuv_order=order)
    for name in ("nv12", "nv21"):
        table[name] = EncodingInfo(1, 1, "yuv420sp", yuv_order=name)
    for bits, nbytes in (("8U", 1), ("16U", 2)):
        for channels in (1, 2, 3, 4):
            table[f"{bits}C{channels}"] = EncodingInfo(channels, nbytes, "generic")
    return table


#: Supported encodings by name.
ENCODINGS: dict[str, EncodingInfo] = _build_table()

# OpenCV names a Bayer pattern by the 2x2 block that starts at pixel (1, 1),
# ROS by the one at (0, 0); this is cv_bridge's mapping.
_BAYER_TO_BGR = {
    "rggb": "COLOR_BayerBG2BGR",
    "bggr": "COLOR_BayerRG2BGR",
    "gbrg": "COLOR_BayerGR2BGR",
    "grbg": "COLOR_BayerGB2BGR",
}


# OpenCV conversion codes per YUV order: (to BGR, to gray).
_YUV_CODES = {
    "uyvy": ("COLOR_YUV2BGR_UYVY", "COLOR_YUV2GRAY_UYVY"),
    "yuyv": ("COLOR_YUV2BGR_YUY2", "COLOR_YUV2GRAY_YUY2"),
    "nv12": ("COLOR_YUV2BGR_NV12", "COLOR_YUV2GRAY_NV12"),
    "nv21": ("COLOR_YUV2BGR_NV21", "COLOR_YUV2GRAY_NV21"),
}


class UnsupportedEncodingError(InvalidInputError):
    """An ``encoding`` this library cannot decode (a camera setting, not a damaged frame).

    Attributes
    ----------
    encoding : str
        The encoding as received (``repr`` of it when it is not a string).
    supported : tuple of str
        Every supported encoding, sorted.

    The message reads ``encoding 'xyz' is not supported: supported are ...``
    and says what to do. The node and the CLI report it once per encoding,
    apart from unreadable frames.
    """

    def __init__(self, encoding) -> None:
        self.encoding = encoding if isinstance(encoding, str) else repr(encoding)
        self.supported = tuple(sorted(ENCODINGS))
        super().__init__(
            f"encoding {self.encoding!r} is not supported: supported are {', '.join(self.supported)}; set the "
            "camera driver to one of them (e.g. its pixel_format parameter), or republish as mono8/bgr8"
        )


def encoding_info(encoding: str) -> EncodingInfo:
    """Look up an encoding; :class:`UnsupportedEncodingError` lists the supported ones."""
    try:
        return ENCODINGS[encoding]
    except (KeyError, TypeError):
        raise UnsupportedEncodingError(encoding) from None


def image_from_buffer(
    encoding: str,
    width: int,
    height: int,
    step: int,
    data,
    is_bigendian: bool = False,
) -> np.ndarray:
    """View an image message's bytes as an array.

    Parameters
    ----------
    encoding : str
        ROS image encoding, e.g. ``"mono8"``, ``"bgr8"``, ``"bayer_rggb8"``.
    width, height : int
        Image size in pixels.
    step : int
        Bytes per row (rows may be padded: ``step >= width * bytes_per_pixel``).
    data : bytes-like
        At least ``step * height`` bytes (``bytes``, ``bytearray``, ``memoryview``,
        ``array.array('B')`` or a uint8 ndarray).
    is_bigendian : bool
        Byte order of 16-bit samples.

    Returns
    -------
    ndarray
        ``(height, width)`` or ``(height, width, channels)``, uint8 or uint16 in
        native byte order. A read-only view of ``data`` when no conversion is
        needed (8-bit data, or 16-bit data already in native order).

    Raises
    ------
    InvalidInputError
        Unknown encoding, non-positive size, ``step`` too small or too few bytes.
    """
    info = encoding_info(encoding)
    width, height, step = int(width), int(height), int(step)
    if width <= 0 or height <= 0:
        raise InvalidInputError(f"image size must be positive, got {width}x{height}")
    _check_yuv_size(info, encoding, width, height)
    row_bytes = width * info.channels * info.bytes_per_channel
    if step < row_bytes:
        raise InvalidInputError(f"step {step} is smaller than one row of {width} {encoding} pixels ({row_bytes} bytes)")
    if info.bytes_per_channel > 1 and step % info.bytes_per_channel:
        raise InvalidInputError(f"step {step} is not a multiple of the {info.bytes_per_channel}-byte sample size")
    buffer = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1)
    if buffer.dtype != np.uint8:
        buffer = buffer.view(np.uint8)
    buffer_rows = height * 3 // 2 if info.layout == "yuv420sp" else height
    if buffer.size < step * buffer_rows:
        needed = (
            f"step * height * 3 / 2 = {step} * {height} * 3 / 2"
            if buffer_rows != height
            else (f"step * height = {step} * {height}")
        )
        raise InvalidInputError(
            f"image data has {buffer.size} bytes, fewer than {needed}; "
            "the message is truncated or its header fields are wrong"
        )
    rows = buffer[: step * buffer_rows].reshape(buffer_rows, step)[:, :row_bytes]
    if info.layout == "yuv420sp":
        return rows  # (height * 3 // 2, width): the Y plane, then the interleaved chroma rows
    if info.bytes_per_channel == 1:
        pixels = rows
    else:
        order = ">" if is_bigendian else "<"
        # view() needs contiguous rows; a padded step makes a copy first.
        rows = np.ascontiguousarray(rows)
        pixels = rows.view(np.dtype(f"{order}u2"))
        if not pixels.dtype.isnative:
            pixels = pixels.astype(np.uint16)
    if info.channels == 1:
        return pixels.reshape(height, width)
    return pixels.reshape(height, width, info.channels)


def _check_yuv_size(info: EncodingInfo, encoding: str, width: int, height: int) -> None:
    """Chroma is shared by 2 pixels (4:2:2) or 2x2 pixels (4:2:0): odd sizes cannot be decoded."""
    if info.layout == "yuv422" and width % 2:
        raise InvalidInputError(
            f"{encoding} needs an even width (two pixels share one U and one V sample), got {width}x{height}; "
            "the header's width is wrong or the camera mode is not 4:2:2"
        )
    if info.layout == "yuv420sp" and (width % 2 or height % 2):
        raise InvalidInputError(
            f"{encoding} needs an even width and height (2x2 pixels share one U and one V sample), "
            f"got {width}x{height}; the header's size is wrong or the camera mode is not 4:2:0"
        )


def image_to_buffer(image: np.ndarray, encoding: str) -> tuple[int, int, int, bytes]:
    """Pack an array for an image message (little-endian, unpadded rows).

    Parameters
    ----------
    image : ndarray
        ``(height, width)`` or ``(height, width, channels)`` matching ``encoding``.
    encoding : str

    Returns
    -------
    (width, height, step, data)
        ``is_bigendian`` is always 0 for the returned data.
    """
    info = encoding_info(encoding)
    image = np.asarray(image)
    if info.layout == "yuv420sp":
        if image.ndim != 2 or image.shape[0] % 3 or image.dtype != np.uint8:
            raise InvalidInputError(
                f"{encoding} needs a uint8 array of shape (height * 3 // 2, width) (Y plane, then chroma), "
                f"got {image.dtype} {image.shape}"
            )
        height, width = image.shape[0] * 2 // 3, image.shape[1]
        _check_yuv_size(info, encoding, width, height)
        return width, height, width, np.ascontiguousarray(image).tobytes()
    if info.layout == "yuv422" and image.ndim == 3:
        _check_yuv_size(info, encoding, image.shape[1], image.shape[0])
    expected_ndim = 2 if info.channels == 1 else 3
    if image.ndim == 3 and info.channels == 1 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != expected_ndim or (expected_ndim == 3 and image.shape[2] != info.channels):
        raise InvalidInputError(
            f"{encoding} needs an array of shape (height, width"
            f"{f', {info.channels}' if info.channels > 1 else ''}), got {image.shape}"
        )
    if image.dtype != info.dtype:
        if (
            not np.issubdtype(image.dtype, np.integer)
            or image.min(initial=0) < 0
            or image.max(initial=0) > np.iinfo(info.dtype).max
        ):
            raise InvalidInputError(f"{encoding} needs {info.dtype} values, got {image.dtype}")
        image = image.astype(info.dtype)
    height, width = image.shape[:2]
    data = np.ascontiguousarray(image, dtype=info.dtype.newbyteorder("<")).tobytes()
    return width, height, width * info.channels * info.bytes_per_channel, data


def _to_8bit(image: np.ndarray) -> np.ndarray:
    # cv_bridge's 16 -> 8 bit conversion: keep the high byte.
    return (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else image


def _check_yuv_array(image: np.ndarray, info: EncodingInfo, encoding: str) -> None:
    if info.layout == "yuv420sp":
        ok = image.ndim == 2 and image.shape[0] % 3 == 0 and image.shape[0] and image.shape[1] % 2 == 0
        ok = ok and (image.shape[0] * 2 // 3) % 2 == 0
        want = "(height * 3 // 2, width) with even height and width"
    else:
        ok = image.ndim == 3 and image.shape[2] == 2 and image.shape[1] % 2 == 0
        want = "(height, width, 2) with even width"
    if not ok or image.dtype != np.uint8:
        raise InvalidInputError(f"{encoding} needs a uint8 array of shape {want}, got {image.dtype} {image.shape}")


def to_bgr(image: np.ndarray, encoding: str) -> np.ndarray:
    """Colour image as OpenCV BGR (uint8 or uint16 kept), debayering Bayer mosaics.

    Mono images are replicated to three channels; ``generic`` encodings must
    have 1, 3 or 4 channels and are taken as mono/BGR/BGRA.
    """
    import cv2

    info = encoding_info(encoding)
    if info.layout == "bayer":
        return cv2.cvtColor(np.ascontiguousarray(image), getattr(cv2, _BAYER_TO_BGR[info.bayer_pattern]))
    if info.yuv_order:
        _check_yuv_array(image, info, encoding)
        return cv2.cvtColor(np.ascontiguousarray(image), getattr(cv2, _YUV_CODES[info.yuv_order][0]))
    if info.layout == "mono" or (info.layout == "generic" and info.channels == 1):
        return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_GRAY2BGR)
    if info.layout == "rgb":
        return np.ascontiguousarray(image[:, :, ::-1])
    if info.layout == "rgba":
        return np.ascontiguousarray(image[:, :, 2::-1])
    if info.layout in ("bgr", "generic") and info.channels == 3:
        return image
    if info.layout in ("bgra", "generic") and info.channels == 4:
        return np.ascontiguousarray(image[:, :, :3])
    raise InvalidInputError(f"cannot convert {encoding} ({info.channels} channels) to BGR")


def to_gray(image: np.ndarray, encoding: str, *, eight_bit: bool = True) -> np.ndarray:
    """Single-channel image for detection.

    Parameters
    ----------
    image : ndarray
        As returned by :func:`image_from_buffer` for ``encoding``.
    encoding : str
    eight_bit : bool
        Convert 16-bit images to uint8 (high byte, as cv_bridge does).

    Returns
    -------
    ndarray
        ``(height, width)`` uint8 (or uint16 when ``eight_bit`` is False).
    """
    import cv2

    info = encoding_info(encoding)
    if info.yuv_order:
        _check_yuv_array(image, info, encoding)
        # COLOR_YUV2GRAY_* is a copy of the Y samples: take them without the copy.
        if info.layout == "yuv420sp":
            return image[: image.shape[0] * 2 // 3]
        return image[:, :, 1 if info.yuv_order == "uyvy" else 0]
    if info.channels == 1 and info.layout != "bayer":
        gray = image
    elif info.layout == "bayer":
        gray = cv2.cvtColor(to_bgr(image, encoding), cv2.COLOR_BGR2GRAY)
    elif info.layout == "rgb":
        gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    elif info.layout == "rgba":
        gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGBA2GRAY)
    elif info.channels == 4:
        gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGRA2GRAY)
    elif info.channels == 3:
        gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
    else:
        raise InvalidInputError(f"cannot convert {encoding} ({info.channels} channels) to gray")
    return _to_8bit(gray) if eight_bit else gray


# ----------------------------------------------------------------------------- encoding YUV (simulation, tests)


def _pack_yuv(Y: np.ndarray, U: np.ndarray, V: np.ndarray, encoding: str) -> np.ndarray:
    """Full-resolution planes (uint8-ranged ints) -> the encoding's array, chroma averaged over shared pixels."""
    info = encoding_info(encoding)
    if not info.yuv_order:
        raise InvalidInputError(f"{encoding} is not a YUV encoding; YUV ones are {', '.join(_yuv_names())}")
    height, width = Y.shape
    _check_yuv_size(info, encoding, width, height)
    U, V = U.astype(np.int32), V.astype(np.int32)
    if info.layout == "yuv422":
        u = (U[:, 0::2] + U[:, 1::2] + 1) // 2  # one U, V per horizontal pixel pair
        v = (V[:, 0::2] + V[:, 1::2] + 1) // 2
        out = np.empty((height, width, 2), np.uint8)
        luma, chroma = (1, 0) if info.yuv_order == "uyvy" else (0, 1)
        out[:, :, luma] = Y
        out[:, 0::2, chroma] = u
        out[:, 1::2, chroma] = v
        return out
    u = (U[0::2, 0::2] + U[0::2, 1::2] + U[1::2, 0::2] + U[1::2, 1::2] + 2) // 4  # one per 2x2 block
    v = (V[0::2, 0::2] + V[0::2, 1::2] + V[1::2, 0::2] + V[1::2, 1::2] + 2) // 4
    out = np.empty((height * 3 // 2, width), np.uint8)
    out[:height] = Y
    first, second = (u, v) if info.yuv_order == "nv12" else (v, u)
    out[height:, 0::2] = first
    out[height:, 1::2] = second
    return out


def _yuv_names() -> list[str]:
    return sorted(name for name, info in ENCODINGS.items() if info.yuv_order)


def yuv_from_bgr(bgr: np.ndarray, encoding: str) -> np.ndarray:
    """Encode a BGR uint8 image as a YUV camera would (BT.601, Y in 16..235, chroma in 16..240).

    The integer form of ITU-R BT.601 "studio swing" (the one OpenCV's
    ``COLOR_YUV2BGR_*`` decoders invert):
    ``Y = ((66 R + 129 G + 25 B + 128) >> 8) + 16``,
    ``U = ((-38 R - 74 G + 112 B + 128) >> 8) + 128``,
    ``V = ((112 R - 94 G - 18 B + 128) >> 8) + 128``; chroma is averaged over
    the pixels that share it.

    Parameters
    ----------
    bgr : ndarray, shape (height, width, 3), uint8
    encoding : str
        One of the YUV encodings.

    Returns
    -------
    ndarray
        In the encoding's layout (see the module docstring).
    """
    bgr = np.asarray(bgr)
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise InvalidInputError(f"yuv_from_bgr needs a uint8 (height, width, 3) image, got {bgr.dtype} {bgr.shape}")
    B, G, R = (bgr[:, :, k].astype(np.int32) for k in range(3))
    Y = ((66 * R + 129 * G + 25 * B + 128) >> 8) + 16
    U = ((-38 * R - 74 * G + 112 * B + 128) >> 8) + 128
    V = ((112 * R - 94 * G - 18 * B + 128) >> 8) + 128
    return _pack_yuv(Y, U, V, encoding)


def yuv_from_gray(gray: np.ndarray, encoding: str, chroma: tuple[int, int] = (128, 128)) -> np.ndarray:
    """A YUV image whose luma is ``gray`` exactly: a colour camera's twin of a mono8 one.

    Parameters
    ----------
    gray : ndarray, shape (height, width), uint8
    encoding : str
        One of the YUV encodings.
    chroma : (int, int)
        Constant ``(U, V)``; ``(128, 128)`` is no colour.
    """
    gray = np.asarray(gray)
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise InvalidInputError(f"yuv_from_gray needs a uint8 (height, width) image, got {gray.dtype} {gray.shape}")
    U = np.full(gray.shape, int(chroma[0]), np.int32)
    V = np.full(gray.shape, int(chroma[1]), np.int32)
    return _pack_yuv(gray, U, V, encoding)


# ----------------------------------------------------------------------------- compressed images

#: :attr:`CompressedImageError.reason` keys (the node counts rejections by them).
NO_DATA = "data"
UNDECODABLE = "decode"


class CompressedImageError(InvalidInputError):
    """A compressed image that cannot be used; ``reason`` is :data:`NO_DATA` or :data:`UNDECODABLE`."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def decode_compressed(data, format: str = "") -> np.ndarray:
    """Decode a ``sensor_msgs/CompressedImage`` payload with ``cv2.imdecode``.

    Parameters
    ----------
    data : bytes-like
        The message's ``data`` (``bytes``, ``array.array('B')``, a uint8 array, ...).
    format : str
        The message's ``format`` (``"jpeg"``, ``"png"``, ``"bgr8; jpeg compressed bgr8"``).
        OpenCV recognises the codec from the bytes; the format only names it in errors.

    Returns
    -------
    ndarray
        ``(height, width)`` gray or ``(height, width, 3|4)`` in OpenCV's BGR(A)
        order, uint8 or uint16 (16-bit PNG), as ``cv2.IMREAD_UNCHANGED`` gives.

    Raises
    ------
    CompressedImageError
        ``reason`` :data:`NO_DATA` if there are no bytes (or ``data`` is not
        bytes-like), :data:`UNDECODABLE` if OpenCV cannot decode them or they
        decode to something other than a 1-, 3- or 4-channel uint8/uint16 image.
    """
    import cv2

    label = str(format)[:40]
    try:
        buffer = np.frombuffer(data, dtype=np.uint8) if len(data) else np.zeros(0, np.uint8)
    except (TypeError, ValueError):
        try:
            buffer = np.frombuffer(bytes(data), dtype=np.uint8)
        except (TypeError, ValueError, OverflowError):
            raise CompressedImageError(
                NO_DATA, f"compressed image ({label!r}) data must be bytes, got {type(data).__name__}"
            ) from None
    if buffer.size == 0:
        raise CompressedImageError(NO_DATA, f"compressed image ({label!r}) has no data")
    try:
        image = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise CompressedImageError(
            UNDECODABLE,
            f"could not decode a {buffer.size}-byte compressed image of format {label!r}: {str(exc)[:200]}",
        ) from None
    if image is None or image.size == 0:
        raise CompressedImageError(
            UNDECODABLE, f"could not decode a {buffer.size}-byte compressed image of format {label!r}"
        )
    channels = 1 if image.ndim == 2 else image.shape[2]
    if channels not in (1, 3, 4) or image.dtype not in (np.uint8, np.uint16):
        raise CompressedImageError(
            UNDECODABLE,
            f"compressed image ({label!r}) decoded to an unsupported {image.dtype} image of shape {image.shape}",
        )
    return image


def compressed_to_gray(data, format: str = "", *, eight_bit: bool = True) -> np.ndarray:
    """Decode a ``CompressedImage`` payload to a ``(height, width)`` gray image for detection.

    As :func:`decode_compressed`, then :func:`to_gray` (``eight_bit`` as there:
    a 16-bit PNG keeps its 16 bits when False).
    """
    image = decode_compressed(data, format)
    encoding = {1: "mono8", 3: "bgr8", 4: "bgra8"}[1 if image.ndim == 2 else image.shape[2]]
    if image.dtype == np.uint16:
        encoding = encoding.replace("8", "16")
    return to_gray(image, encoding, eight_bit=eight_bit)
