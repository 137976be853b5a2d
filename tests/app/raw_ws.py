"""A websocket client that speaks viser's wire format without a browser (for the app's security tests).

``RawClient(port, origin=..., host=..., path=..., cookie=...)`` connects as viser's own client does (subprotocol
``viser-v<version>``); ``send(type, **fields)`` sends one message (msgpack, as the browser does),
``send_raw(bytes)`` anything; ``receive(seconds)`` decodes what the server sent (zstd-compressed msgpack
windows) into message dicts, ``wait_for(pred, seconds)`` returns the first that matches.
"""

from __future__ import annotations

import socket
import time
from typing import Any, Callable

import msgspec
import viser
import websockets.sync.client as ws_client
import zstandard


def connect(port: int, *, origin: str | None = "default", host: str | None = None, path: str = "/",
            cookie: str | None = None) -> Any:
    """A websockets sync connection; ``origin="default"`` sends the page's own origin, None sends none."""
    headers = {} if cookie is None else {"Cookie": cookie}
    if origin == "default":
        origin = f"http://localhost:{port}"
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)  # the Host header comes from the URI
    return ws_client.connect(f"ws://{host or f'localhost:{port}'}{path}", sock=sock,
                             subprotocols=[f"viser-v{viser.__version__}"], origin=origin,
                             additional_headers=headers or None, max_size=None, open_timeout=10, compression=None)


def decode_window(raw: bytes) -> list[dict[str, Any]]:
    """One server frame -> its messages (binary buffers left out)."""
    n_inner = int.from_bytes(raw[0:8], "little")
    n_comp = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16:16 + n_comp], max_output_size=n_inner)
    return list(msgspec.msgpack.decode(inner)["messages"])


class RawClient:
    """A connected client; ``hello()`` sends the camera message after which viser counts it as a client (and
    runs GUI callbacks for it)."""

    def __init__(self, port: int, hello: bool = True, **kw: Any) -> None:
        self.ws = connect(port, **kw)
        if hello:
            self.hello()

    def hello(self) -> None:
        self.send("ViewerCameraMessage", wxyz=[1.0, 0.0, 0.0, 0.0], position=[0.0, 0.0, 5.0], fov=1.0, near=0.01,
                  far=100.0, image_height=600, image_width=800, look_at=[0.0, 0.0, 0.0], up_direction=[0.0, 0.0, 1.0])

    def send(self, type_: str, **fields: Any) -> None:
        self.ws.send(msgspec.msgpack.encode({"type": type_, **fields}))

    def set_value(self, uuid: str, value: Any, **extra: Any) -> None:
        self.send("GuiUpdateMessage", uuid=uuid, updates={"value": value, **extra})

    def send_raw(self, data: bytes | str) -> None:
        self.ws.send(data)

    def receive(self, seconds: float) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                raw = self.ws.recv(timeout=max(end - time.monotonic(), 0.01))
            except TimeoutError:
                break
            if isinstance(raw, bytes):
                out += decode_window(raw)
        return out

    def wait_for(self, pred: Callable[[dict[str, Any]], bool], seconds: float = 20.0) -> dict[str, Any] | None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for m in self.receive(min(0.5, max(end - time.monotonic(), 0.01))):
                if pred(m):
                    return m
        return None

    def close(self) -> None:
        self.ws.close()


def notification(title: str, text: str = "") -> Callable[[dict[str, Any]], bool]:
    """A ``wait_for`` predicate: a notification with this title whose body contains ``text``."""
    def pred(m: dict[str, Any]) -> bool:
        props = m.get("props") or {}
        return (m.get("type") == "NotificationShowMessage" and props.get("title") == title
                and text in str(props.get("body", "")))
    return pred
