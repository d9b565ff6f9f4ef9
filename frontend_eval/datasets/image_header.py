"""Image sizes from file headers, without decoding: PNG (signature, IHDR with its CRC, a closing IEND chunk) and
JPEG (SOI, markers scanned to the SOFn segment, a closing EOI). ``None`` means "cannot tell cheaply" (another
format, a damaged header, a file that does not end as it should): the caller decodes the file to decide."""

from __future__ import annotations

import zlib
from pathlib import Path

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # length 0, type IEND, CRC 0xAE426082: the same 12 bytes in every PNG
JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"
# SOF0..SOF15 without DHT (C4), JPG (C8) and DAC (CC): the frame header holds precision, height, width.
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
JPEG_STANDALONE = frozenset(range(0xD0, 0xD8)) | {0x01}  # RSTn and TEM carry no length field
HEAD_BYTES = 4096  # enough for a PNG's IHDR and a plain JPEG's SOF; a JPEG with large APPn segments is read whole
TAIL_BYTES = len(PNG_IEND)


def _be16(b: bytes, i: int) -> int:
    """Big-endian uint16 at b[i]."""
    return (b[i] << 8) | b[i + 1]


def png_size(head: bytes, tail: bytes) -> tuple[int, int] | None:
    """(height, width) from a PNG's IHDR when the signature, IHDR (length 13, CRC) and the closing IEND are right."""
    if len(head) < 33 or not head.startswith(PNG_SIGNATURE) or not tail.endswith(PNG_IEND):
        return None
    length, ctype, data, crc = int.from_bytes(head[8:12], "big"), head[12:16], head[16:29], head[29:33]
    if length != 13 or ctype != b"IHDR" or zlib.crc32(ctype + data) != int.from_bytes(crc, "big"):
        return None
    width, height = int.from_bytes(data[0:4], "big"), int.from_bytes(data[4:8], "big")
    return (height, width) if 0 < width < 2**31 and 0 < height < 2**31 else None


def jpeg_size(head: bytes, tail: bytes) -> tuple[int, int] | None:
    """(height, width) from a JPEG's SOFn segment, scanning the markers after SOI; None when the file does not end
    with EOI, a marker is malformed, the scan starts first, or ``head`` ends before the SOFn segment."""
    if not head.startswith(JPEG_SOI) or not tail.endswith(JPEG_EOI):
        return None
    pos, n = 2, len(head)
    while pos < n:
        if head[pos] != 0xFF:
            return None
        while pos < n and head[pos] == 0xFF:  # fill bytes
            pos += 1
        if pos >= n:
            return None
        marker = head[pos]
        pos += 1
        if marker in JPEG_STANDALONE:
            continue
        if marker in (0xD8, 0xD9, 0xDA) or pos + 2 > n:  # SOI/EOI again, or the scan before any frame header
            return None
        seg = _be16(head, pos)
        if seg < 2:
            return None
        if marker in JPEG_SOF:
            if seg < 8 or pos + 7 > n:
                return None
            height, width = _be16(head, pos + 3), _be16(head, pos + 5)
            return (height, width) if height > 0 and width > 0 else None  # height 0: defined later by DNL
        pos += seg
    return None


def header_size(head: bytes, tail: bytes) -> tuple[int, int] | None:
    """(height, width) of a PNG or JPEG from its first bytes ``head`` and last bytes ``tail``; None otherwise."""
    if head.startswith(PNG_SIGNATURE):
        return png_size(head, tail)
    if head.startswith(JPEG_SOI):
        return jpeg_size(head, tail)
    return None


def read_header_size(path: str | Path) -> tuple[int, int] | None:
    """header_size of a file (its first HEAD_BYTES and last TAIL_BYTES; a JPEG whose SOFn lies further is read
    whole); None when the file cannot be opened or the header does not tell."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEAD_BYTES)
            size = fh.seek(0, 2)
            if size <= len(head):
                return header_size(head, head)
            fh.seek(size - TAIL_BYTES)
            tail = fh.read(TAIL_BYTES)
            hw = header_size(head, tail)
            if hw is None and head.startswith(JPEG_SOI) and tail.endswith(JPEG_EOI):
                fh.seek(0)
                hw = header_size(fh.read(), tail)
            return hw
    except OSError:
        return None
