"""How long a study clip plays: the GIF's frame delays summed as a browser shows them.

The server refuses a rating for a clip page until the page reported the clip played to its
end, and it refuses such a report sooner than this after the page was first shown
(:meth:`core.study.session.Session.played`), so a crafted message cannot skip the clip.
"""

from __future__ import annotations

from core.errors import PPAError

MIN_DELAY_CS = 2
"""Browsers show a frame whose delay is under this many centiseconds for 10 (Chromium and
Firefox: ``delay <= 1`` -> 100 ms)."""


def gif_seconds(data: bytes, where: str = "clip") -> float:
    """Seconds one play of the GIF ``data`` takes in a browser (its frames' delays summed,
    delays under :data:`MIN_DELAY_CS` counted as 10 centiseconds).

    Raises :class:`PPAError` naming ``where`` when ``data`` is no GIF or ends early.
    """
    if data[:6] not in (b"GIF87a", b"GIF89a"):
        raise PPAError(f"{where} is not a GIF (it starts {data[:6]!r})")

    def need(at: int, n: int) -> None:
        if at + n > len(data):
            raise PPAError(f"{where}: the GIF ends early (byte {at} of {len(data)})")

    def skip_sub_blocks(at: int) -> int:
        while True:
            need(at, 1)
            size = data[at]
            at += 1
            if size == 0:
                return at
            need(at, size)
            at += size

    need(6, 7)
    packed = data[10]
    at = 13 + (3 * 2 ** ((packed & 7) + 1) if packed & 0x80 else 0)
    total_cs, delay = 0, 0
    while True:
        need(at, 1)
        tag = data[at]
        if tag == 0x3B:  # trailer
            break
        if tag == 0x21:  # an extension: a graphic control one holds the next frame's delay
            need(at, 2)
            if data[at + 1] == 0xF9:
                need(at, 6)
                delay = data[at + 4] | data[at + 5] << 8
            at = skip_sub_blocks(at + 2)
        elif tag == 0x2C:  # an image: one frame
            need(at, 11)
            local = data[at + 9]
            at += 10 + (3 * 2 ** ((local & 7) + 1) if local & 0x80 else 0)
            at = skip_sub_blocks(at + 1)  # after the LZW minimum code size
            total_cs += delay if delay >= MIN_DELAY_CS else 10
            delay = 0
        else:
            raise PPAError(f"{where}: unexpected GIF block 0x{tag:02x} at byte {at}")
    return total_cs / 100.0
