"""Run slow work (a UMAP fit, a PW-Net load, a colouring of every state) off the event loop,
in a daemon thread.

``loop.run_in_executor`` uses a thread pool whose workers Python joins at exit: a Ctrl-C
while one of them fitted a UMAP waited for the fit (9.5 s measured, up to 15 s reported in
issue #27). A daemon thread is dropped at exit instead, so ``ppa view`` stops at once.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def _settle(fut: asyncio.Future, value: Any, error: BaseException | None) -> None:
    if fut.done():  # the awaiting callback was cancelled meanwhile
        return
    if error is not None:
        fut.set_exception(error)
    else:
        fut.set_result(value)


def in_daemon(fn: Callable[..., T], *args: Any, name: str = "ppa-work") -> asyncio.Future[T]:
    """``fn(*args)`` in a new daemon thread; await the returned future on the running loop."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[T] = loop.create_future()

    def run() -> None:
        value, error = None, None
        try:
            value = fn(*args)
        except BaseException as e:  # noqa: BLE001 - handed to the awaiting coroutine
            error = e
        try:
            loop.call_soon_threadsafe(_settle, fut, value, error)
        except RuntimeError:  # the loop closed (the server stopped): nobody waits any more
            pass

    threading.Thread(target=run, daemon=True, name=name).start()
    return fut
