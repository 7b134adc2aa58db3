"""Export one client's current scene as a standalone HTML file.

viser's ``server.scene.as_html()`` serialises only the server-wide scene, and a client's own
message buffer keeps nothing once sent (it is not persistent). This viewer draws per client
(each client greys its own classes), so the export records while it *redraws* the client's
current scene: a serializer registered on the client connection captures the re-added nodes,
after the server-wide state (up direction, initial camera) from the broadcast buffer. The
result is viser's stock client page with the recording embedded
(``window.__VISER_EMBED_DATA__``): it opens from disk with no server. This uses viser 1.1's
private connection objects; ``tests/viewer/test_callbacks.py`` pins the behaviour.
"""

from __future__ import annotations

import html
import re
from collections.abc import Callable

import viser


def client_scene_html(server: viser.ViserServer, client: viser.ClientHandle,
                      redraw: Callable[[], None], dark_mode: bool = False) -> str:
    """Standalone HTML of ``client``'s scene; ``redraw`` must re-add all its scene nodes."""
    # viser internal, pinned <1.2 in pyproject.toml: _websock_connection, _websock_server, _broadcast_buffer,
    # _record_handles, _messages and _insert_message (viser 1.1's scene serializer)
    conn = client._websock_connection  # noqa: SLF001
    ser = conn.get_message_serializer(filter=lambda m: m.include_in_scene_serialization)
    buf = server._websock_server._broadcast_buffer  # noqa: SLF001
    with buf.buffer_lock:
        shared = list(buf.message_from_id.values())
    try:
        redraw()
    except BaseException:
        conn._record_handles.remove(ser)  # noqa: SLF001
        raise
    # server-wide messages first, then the client's redraw
    recorded = ser._messages  # noqa: SLF001 (viser internal, pinned <1.2 in pyproject.toml)
    ser._messages = []  # noqa: SLF001
    for m in shared:
        ser._insert_message(m)  # noqa: SLF001
    ser._messages.extend(recorded)  # noqa: SLF001
    return ser.as_html(dark_mode)


def titled_html(page: str, title: str, legend: str) -> str:
    """``page`` (from :func:`client_scene_html`) with ``title`` as its title and heading, and
    ``legend`` (HTML: class names, markers, colour bar) in a box over the scene's top left."""
    if "<title>" not in page or "</body>" not in page:
        raise ValueError("the exported page has no <title> or </body>: viser's page changed")
    t = html.escape(title)
    page = re.sub(r"<title>.*?</title>", f"<title>{t}</title>", page, count=1, flags=re.S)
    box = ('<div id="ppa-legend" style="position:fixed;top:10px;left:10px;z-index:1000;'
           'max-width:420px;background:rgba(255,255,255,0.92);border-radius:6px;padding:8px 4px;'
           'font-family:sans-serif;box-shadow:0 1px 4px rgba(0,0,0,0.25)">'
           f'<div style="font-weight:bold;padding:0 0.7em 4px">{t}</div>{legend}</div>')
    i = page.rindex("</body>")
    return page[:i] + box + page[i:]
