"""Export one client's current scene as a standalone HTML file.

viser's ``server.scene.as_html()`` serialises only the server-wide scene; this viewer draws
per client (each client greys its own classes), so we build the same serialiser over the
server's broadcast buffer *and* the client's own buffer, in that order. The result is
viser's stock client page with the recording embedded (``window.__VISER_EMBED_DATA__``),
which opens from disk with no server. This reads viser 1.1's private buffers; the test
``tests/viewer/test_export.py`` pins the behaviour.
"""

from __future__ import annotations

import viser
from viser.infra import StateSerializer


def client_scene_html(server: viser.ViserServer, client: viser.ClientHandle, dark_mode: bool = False) -> str:
    conn = client._websock_connection  # noqa: SLF001
    ser = StateSerializer(conn, filter=lambda m: m.include_in_scene_serialization)
    with conn._record_lock:  # noqa: SLF001
        conn._record_handles.append(ser)  # noqa: SLF001 - serialize() unregisters it
        for buf in (server._websock_server._broadcast_buffer, conn.get_message_buffer()):  # noqa: SLF001
            with buf.buffer_lock:
                msgs = list(buf.message_from_id.values())
            for m in msgs:
                ser._insert_message(m)  # noqa: SLF001
    return ser.as_html(dark_mode)
