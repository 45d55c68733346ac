"""`TxQueueFull`, the controller's answer to a full software TX queue (SocketCAN's ENOBUFS).

It subclasses python-can's `CanOperationError`, so callers catch it as any python-can backend's
send failure. It lives apart from `controller.py` because that module is compiled and this
class must not be: mypyc, which cannot see python-can's types while it builds, turned it into a
native class laid out like a plain object, and raising it wrote the exception's fields past the
end of the instance (the compiled core's heap corruption; hil_tests/test_compiled_core.py keeps
compiled classes off third-party bases).
"""

from __future__ import annotations

import can


class TxQueueFull(can.CanOperationError):
    """The software TX queue is full (SocketCAN answers ENOBUFS)."""
