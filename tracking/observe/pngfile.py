"""Checking a silhouette PNG's bytes before any decoder sees them.

:func:`check_png` walks the chunks (signature, lengths, CRCs, IHDR, PLTE, IDAT, IEND) and inflates
the image data to the size the header implies, with valid row filters. The CRCs cover every byte
after the signature, so a truncated file or any changed byte is refused here, with one message,
and never reaches libpng (which prints its complaints on stderr). Used up front for every PNG of a
sequence (:func:`gcmfa.tracking.observe.sequence.open_sequence`) and again when a frame is read
(:func:`gcmfa.tracking.observe.observations.read_mask`).
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError

#: The largest PNG file accepted (an 8-bit 8192 x 8192 mask stored uncompressed is 64 MiB).
MAX_PNG_BYTES = 80 * 2**20

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# PNG colour type -> (channels, allowed bit depths) for the masks: 8 bits per sample at most
_PNG_COLOUR = {0: (1, (1, 2, 4, 8)), 2: (3, (8,)), 3: (1, (1, 2, 4, 8)), 4: (2, (8,)), 6: (4, (8,))}


class PngInfo(NamedTuple):
    """What :func:`check_png` learns of a PNG: its size, bit depth, colour type, interlace flag
    and its concatenated IDAT payload (the zlib stream of the image)."""

    width: int
    height: int
    bit_depth: int
    colour_type: int
    interlace: int
    idat: bytes


def check_png(data: bytes, where, width: int | None = None, height: int | None = None) -> PngInfo:
    """Check a PNG file's bytes, short of decoding its pixels.

    The signature, every chunk's length and CRC, an IHDR first (of ``width`` x ``height`` if
    given; at most 8 bits per sample), a PLTE before the IDATs of a palette image, at least one
    IDAT and the closing IEND; then the image data inflated: a whole zlib stream of the size the
    header implies, with valid row filters. The CRCs cover every byte of a PNG after its
    signature, so a truncated file or any changed byte is caught here; what passes decodes.

    Raises:
      InputError: ``where: not a readable image (...)`` or a size or depth message.
    """

    def bad(reason):
        return InputError(f"{where}: not a readable image ({reason})")

    if not data.startswith(_PNG_SIGNATURE):
        raise bad("not a PNG file")
    pos, n, ihdr, idat, plte = len(_PNG_SIGNATURE), len(data), None, [], False
    while True:
        if pos + 12 > n:
            raise bad("truncated")
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 12 + length
        if end > n:
            raise bad("truncated")
        body = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : end])
        if zlib.crc32(ctype + body) != crc:
            raise bad(f"damaged {ctype.decode('latin-1')!r} chunk at byte {pos}")
        if ihdr is None:
            if ctype != b"IHDR" or length != 13:
                raise bad("no IHDR header")
            ihdr = struct.unpack(">IIBBBBB", body)
        elif ctype == b"PLTE":
            plte = True
        elif ctype == b"IDAT":
            idat.append(body)
        elif ctype == b"IEND":
            break
        pos = end
    w, h, depth, colour, compression, filtering, interlace = ihdr
    if colour not in _PNG_COLOUR or depth not in (1, 2, 4, 8, 16) or compression or filtering:
        raise bad(f"invalid header: colour type {colour}, bit depth {depth}")
    if interlace not in (0, 1) or w == 0 or h == 0:
        raise bad(f"invalid header: {w}x{h}, interlace {interlace}")
    if depth not in _PNG_COLOUR[colour][1]:
        raise InputError(f"{where}: a {depth}-bit image; silhouettes are 8-bit masks")
    if not idat or (colour == 3 and not plte):
        raise bad("no image data")
    if width is not None and height is not None and (w, h) != (width, height):
        raise InputError(f"{where}: image is {w}x{h}, expected {width}x{height}")
    info = PngInfo(w, h, depth, colour, interlace, b"".join(idat))
    _check_png_data(info, where)
    return info


_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
          (0, 1, 1, 2))  # fmt: skip


def _check_png_data(info: PngInfo, where) -> None:
    """Inflate a PNG's image data and check its length and row filters, so that the decoder
    never meets a damaged stream (libpng would print its complaints on stderr)."""
    bits = _PNG_COLOUR[info.colour_type][0] * info.bit_depth
    if info.interlace:  # Adam7: seven sub-images (x0, y0, dx, dy), each row with a filter byte
        passes = [(-(-(info.width - x0) // dx), -(-(info.height - y0) // dy))
                  for x0, y0, dx, dy in _ADAM7]  # fmt: skip
    else:
        passes = [(info.width, info.height)]
    rows = [(1 + (w * bits + 7) // 8, h) for w, h in passes if w > 0 and h > 0]
    expected = sum(size * h for size, h in rows)
    inflate = zlib.decompressobj()
    try:
        raw = inflate.decompress(info.idat, expected + 1)
    except zlib.error as err:
        raise InputError(f"{where}: not a readable image (damaged image data: {err})") from None
    if len(raw) != expected or not inflate.eof:
        raise InputError(f"{where}: not a readable image (image data of the wrong length)")
    data, start = np.frombuffer(raw, np.uint8), 0
    for size, h in rows:
        if data[start : start + size * h : size].max(initial=0) > 4:
            raise InputError(f"{where}: not a readable image (bad row filter)")
        start += size * h


def read_png_bytes(path: str | os.PathLike) -> bytes:
    """The bytes of a silhouette PNG (refusing a folder or a file too large to be a mask)."""
    path = Path(path)
    try:
        if not path.is_file():
            raise InputError(f"{path}: not a readable image (not a file)")
        if path.stat().st_size > MAX_PNG_BYTES:
            raise InputError(f"{path}: not a readable image (larger than {MAX_PNG_BYTES} bytes)")
        return path.read_bytes()
    except OSError as err:
        raise InputError(f"{path}: not a readable image ({err.strerror or err})") from None
