"""A size cap on viser uploads, enforced before the file is buffered whole.

viser 1.1.1 has no upload limit: the browser sends ``FileTransferStartUpload`` (with the
declared size) and then 512 KB ``FileTransferPart`` messages, and the server keeps every part in
memory until the last one arrives. :class:`UploadGuard` registers its own handlers for those two
messages on the server's websocket interface (they run before the per-client GUI's handlers):
a transfer whose declared size is over the button's limit, or whose parts add up to more than
that limit or than it declared, is dropped from viser's buffers at once and later parts are
ignored; the user is told in plain words. It also remembers each client's newest transfer per
button, so that the app can hide viser's own "File uploaded successfully" toast when it shows
its answer (:meth:`UploadGuard.hide_upload_toast`).

This uses viser's private message classes and GUI buffers: the version is pinned in
``environment.txt`` (viser 1.1.1).
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any

import viser
from viser import _messages

#: Limit for upload buttons the guard was not told about, bytes.
DEFAULT_LIMIT_BYTES = 50 * 1024 * 1024


class UploadGuard:
    """Per-button upload caps for one :class:`viser.ViserServer` (see the module docstring)."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self._lock = threading.Lock()
        self._limits: dict[str, int] = {}
        self._seen: dict[str, tuple[int, int, str, int]] = {}  # transfer -> client, bytes, ...
        self._rejected: set[str] = set()
        self._latest: dict[tuple[int, str], str] = {}
        #: Transfers refused (file name, declared bytes), for tests and logs.
        self.refused: list[tuple[str, int]] = []
        ws = server._websock_server
        ws.register_handler(_messages.FileTransferStartUpload, self._on_start)
        ws.register_handler(_messages.FileTransferPart, self._on_part)

    def limit(self, handle: Any, limit_bytes: int) -> None:
        """Cap uploads through ``handle`` (an upload button) at ``limit_bytes``."""
        with self._lock:
            self._limits[handle._impl.uuid] = int(limit_bytes)

    def unlimit(self, handle: Any) -> None:
        """Forget the cap of a removed upload button."""
        with self._lock, contextlib.suppress(AttributeError):
            self._limits.pop(handle._impl.uuid, None)

    def forget(self, client_id: int) -> None:
        """Drop what is remembered about a disconnected client."""
        with self._lock:
            for key in [k for k in self._latest if k[0] == client_id]:
                self._latest.pop(key, None)
            for t in [t for t, v in self._seen.items() if v[0] == client_id]:
                self._seen.pop(t, None)

    def _on_start(self, client_id: int, msg: Any) -> None:
        with self._lock:
            limit = self._limits.get(msg.source_component_uuid, DEFAULT_LIMIT_BYTES)
            self._latest[(client_id, msg.source_component_uuid)] = msg.transfer_uuid
            self._seen[msg.transfer_uuid] = (client_id, 0, msg.filename, int(msg.size_bytes))
            too_big = int(msg.size_bytes) > limit
        if too_big:
            self._refuse(client_id, msg.transfer_uuid, msg.filename, int(msg.size_bytes), limit)

    def _on_part(self, client_id: int, msg: Any) -> None:
        with self._lock:
            t = msg.transfer_uuid
            if t in self._rejected:
                self._drop(client_id, t)  # viser may have re-created nothing; make sure
                return
            seen = self._seen.get(t)
            if seen is None:
                return
            cid, got, name, declared = seen
            got += len(msg.content)
            self._seen[t] = (cid, got, name, declared)
            limit = self._limits.get(msg.source_component_uuid, DEFAULT_LIMIT_BYTES)
            over = got > min(limit, declared)
            done = got >= declared
            if done and not over:
                self._seen.pop(t, None)
        if over:
            self._refuse(client_id, t, name, max(got, declared), limit)

    def _refuse(self, client_id: int, transfer: str, name: str, size: int, limit: int) -> None:
        with self._lock:
            self._rejected.add(transfer)
            self._seen.pop(transfer, None)
            self.refused.append((name, size))
        self._drop(client_id, transfer)
        client = self.server.get_clients().get(client_id)
        if client is None:
            return
        with contextlib.suppress(Exception):
            hide_toast(client, transfer)
            client.add_notification(
                "Upload refused",
                f"{name} is {size / 2**20:.1f} MB; files up to {limit / 2**20:.0f} MB are "
                "accepted here. Cut the area or the cloud down and upload again.",
                color="red",
                auto_close_seconds=15.0,
            )

    def _drop(self, client_id: int, transfer: str) -> None:
        """Forget every buffered part of ``transfer`` (server- and client-scoped GUIs)."""
        apis = [self.server.gui]
        client = self.server.get_clients().get(client_id)
        if client is not None:
            apis.append(client.gui)
        for api in apis:
            with contextlib.suppress(Exception):
                api._current_file_upload_states.pop(transfer, None)

    def hide_upload_toast(self, client: Any, handle: Any) -> None:
        """Hide viser's "File uploaded successfully" toast of ``client``'s newest upload through
        ``handle`` (the app shows its own answer instead)."""
        if client is None:
            return
        with self._lock:
            transfer = self._latest.pop((client.client_id, handle._impl.uuid), None)
        if transfer is not None:
            hide_toast(client, transfer)


def hide_toast(client: Any, transfer: str) -> None:
    """Hide the browser's upload progress toast of ``transfer`` (its id is ``upload-<uuid>``)."""
    with contextlib.suppress(Exception):
        client._websock_connection.queue_message(
            _messages.RemoveNotificationMessage(uuid=f"upload-{transfer}")
        )
