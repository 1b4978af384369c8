"""asyncio on a thread of its own: what the QTM RT source and the QTM RT test server share."""

from __future__ import annotations

import asyncio


def run_loop(loop: asyncio.AbstractEventLoop) -> None:
    """Run ``loop`` until it is stopped, then cancel and finish its tasks and close it.

    The target of the thread that owns ``loop``; stop it from outside with
    ``loop.call_soon_threadsafe(loop.stop)``. Finishing the cancelled tasks before closing is
    what keeps asyncio from printing "Task was destroyed but it is pending" at exit.
    """
    asyncio.set_event_loop(loop)
    try:
        loop.run_forever()
    finally:
        pending = asyncio.all_tasks(loop)
        for task in pending:
            task.cancel()
        loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.run_until_complete(loop.shutdown_default_executor())
        loop.close()
