"""Who may talk to the app's server, and which messages reach the GUI: checks viser 1.1.1 does not make itself.

Connections (``Access``): every HTTP request and websocket handshake is checked before viser sees it.
    - ``Host`` must name the address the server listens on (or one given with ``--allow-origin``), so a page that
      re-binds its own DNS name to 127.0.0.1 (DNS rebinding) is refused; for a server bound to every interface
      (0.0.0.0) any host name is accepted because the token below is required there.
    - ``Origin`` (sent by every browser on a websocket) must be the page's own origin (``http://<Host>``) or one
      given with ``--allow-origin``: another site open in the user's browser cannot drive the app.
    - With ``--host`` other than loopback a token is required, as Jupyter does: the printed URL carries
      ``?token=...``; the page's response sets it as an HttpOnly, SameSite=Strict cookie so the websocket (whose
      URL viser's client builds without the query) carries it too. Compared in constant time.
viser calls ``websockets.asyncio.server.serve`` from its own thread while ``ViserServer`` is being made; ``serving``
wraps that one call's ``process_request`` and fails closed (``GuardNotInstalled``) if it did not happen.

Messages (``install_message_filter``, in front of viser's server-side dispatch): a GUI update is passed on only when
it sets ``value`` alone, on a registered control, to a value the control offers (``calib_app.app.controls``); a
gizmo update only with finite numbers, a click in the main view only with screen positions in the view and a
finite ray, a command (the nudge hotkeys) only when it is one the app registered. Message kinds the app has no control
for (uploads, forms, held buttons) are dropped.
"""

from __future__ import annotations

import contextlib
import hmac
import http
import inspect
import ipaddress
import math
import secrets
import threading
from dataclasses import dataclass, field
from http.cookies import SimpleCookie
from typing import Any, Callable, Iterator
from urllib.parse import parse_qs, urlsplit

import websockets.asyncio.server as ws_server
from viser import _messages

from calib_app.app.controls import Controls, Rejected
from calib_app.errors import InputError

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
TOKEN_COOKIE = "calib_app_token"
MAX_GIZMO_POSITION_M = 1.0e4
_DROPPED = (_messages.FileTransferStartUpload, _messages.FileTransferPart, _messages.GuiFormSubmitMessage,
            _messages.GuiFormDirtyMessage, _messages.GuiButtonHoldMessage)
MAX_POINTER_POSITIONS = 2


class GuardNotInstalled(RuntimeError):
    """viser did not open its server the way this module expects: refuse to serve unchecked."""


def is_loopback(host: str) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def is_wildcard(host: str) -> bool:
    return host in ("", "0.0.0.0", "::", "[::]")


def parse_origin(origin: str) -> tuple[str, str, int]:
    """``http://name:port`` -> (scheme, name lowercased, port); ValueError for anything else."""
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname or parts.path not in ("", "/") or parts.query:
        raise ValueError(f"not an origin like http://name:port: {origin!r}")
    port = parts.port or (443 if parts.scheme == "https" else 80)
    return parts.scheme, parts.hostname.lower(), port


def _split_host(value: str) -> tuple[str, int | None]:
    """A Host header -> (name lowercased without brackets, port or None)."""
    parts = urlsplit("//" + value.strip())
    try:
        return (parts.hostname or "").lower(), parts.port
    except ValueError:
        return "", -1


@dataclass
class Access:
    """The connection rules of one server: the address it listens on, extra allowed origins and the token
    (None: no token needed, loopback only). ``port`` is filled in once the server is bound."""

    host: str = "127.0.0.1"
    allow_origins: tuple[str, ...] = ()
    token: str | None = None
    port: int = 0
    _extra: set[tuple[str, int]] = field(default_factory=set, repr=False)

    @classmethod
    def for_host(cls, host: str, allow_origins: tuple[str, ...] = (), token: str | None = None) -> "Access":
        """Rules for ``--host``: a token is made for any address but loopback (unless one is given)."""
        extra = set()
        for origin in allow_origins:
            try:
                _, name, port = parse_origin(origin)
            except ValueError as e:
                raise InputError(None, f"--allow-origin: {e}") from None
            extra.add((name, port))
        if token is None and not is_loopback(host):
            token = secrets.token_urlsafe(24)
        return cls(host=host, allow_origins=tuple(allow_origins), token=token, _extra=extra)

    # ------------------------------------------------------------------------------------------------ checks
    def _host_ok(self, name: str, port: int | None) -> bool:
        if (name, port) in self._extra:
            return True
        if port is not None and port != self.port:
            return False
        if is_wildcard(self.host):
            return True  # any name reaches a wildcard bind; the token is required there
        served = {self.host.lower().strip("[]")}
        if is_loopback(self.host):
            served |= set(LOOPBACK_NAMES)
        return name in served

    def _origin_ok(self, origin: str, host_header: str) -> bool:
        try:
            scheme, name, port = parse_origin(origin)
        except ValueError:
            return False
        if (name, port) in self._extra:
            return True
        h_name, h_port = _split_host(host_header)
        return name == h_name and port == (h_port or (443 if scheme == "https" else 80))

    def _token_ok(self, request: Any) -> bool:
        if self.token is None:
            return True
        given = request_token(request)
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())

    def problem(self, request: Any) -> str | None:
        """Why this request (a websockets ``Request``) is refused, or None when it may go on."""
        hosts, origins = request.headers.get_all("Host"), request.headers.get_all("Origin")
        if len(hosts) != 1 or len(origins) > 1:
            return "expected one Host header and at most one Origin header"
        host_header = hosts[0]
        name, port = _split_host(host_header)
        if not name or not self._host_ok(name, port):
            return f"host {host_header!r} is not the address this server listens on"
        origin = origins[0] if origins else None
        if origin is not None and not self._origin_ok(origin, host_header):
            return f"origin {origin!r} is not allowed (start calib-app with --allow-origin {origin} to allow it)"
        if not self._token_ok(request):
            return "a valid token is needed: open the URL that calib-app printed (it ends in ?token=...)"
        return None

    def process_request(self, inner: Callable | None) -> Callable:
        """A websockets ``process_request`` that refuses what ``problem`` refuses, then calls viser's ``inner``."""

        def process(connection: Any, request: Any) -> Any:
            why = self.problem(request)
            if why is not None:
                return connection.respond(http.HTTPStatus.FORBIDDEN, f"calib-app: {why}\n")
            response = inner(connection, request) if inner is not None else None
            if response is not None and self.token is not None and _query_token(request) is not None:
                response.headers["Set-Cookie"] = (f"{TOKEN_COOKIE}={self.token}; Path=/; HttpOnly; "
                                                  "SameSite=Strict")
            return response

        return process


def _query_token(request: Any) -> str | None:
    values = parse_qs(urlsplit(request.path).query).get("token")
    return values[0] if values else None


def request_token(request: Any) -> str | None:
    """The token of a request: ``?token=`` in its path, else the ``calib_app_token`` cookie."""
    token = _query_token(request)
    if token is not None:
        return token
    cookie = SimpleCookie()
    try:
        cookie.load(request.headers.get("Cookie", ""))
    except Exception:  # a malformed cookie header is no token
        return None
    morsel = cookie.get(TOKEN_COOKIE)
    return None if morsel is None else morsel.value


_SERVE_LOCK = threading.Lock()


@contextlib.contextmanager
def serving(access: Access) -> Iterator[threading.Event]:
    """While this is open, ``websockets.asyncio.server.serve`` applies ``access`` (make the ViserServer inside it).

    Yields an Event set once viser opened its server through the wrapper; ``check_installed`` raises if not.
    """
    original = ws_server.serve
    installed = threading.Event()

    class _GuardedServe(original):  # type: ignore[misc, valid-type]
        def __init__(self, handler: Any, *args: Any, process_request: Any = None, **kwargs: Any) -> None:
            super().__init__(handler, *args, process_request=access.process_request(process_request), **kwargs)
            installed.set()

    with _SERVE_LOCK:
        ws_server.serve = _GuardedServe
        try:
            yield installed
        finally:
            ws_server.serve = original


def check_installed(installed: threading.Event) -> None:
    if not installed.is_set():
        raise GuardNotInstalled("viser opened its server without calib-app's connection checks; refusing to serve "
                                "(is the installed viser the 1.1 series?)")


# ------------------------------------------------------------------------------------------------------ messages
def screen_gui_update(controls: Controls, message: Any) -> str | None:
    """Why a GuiUpdateMessage is refused, or None."""
    if set(message.updates) != {"value"}:
        return f"only a control's value may be set, not {', '.join(sorted(map(str, message.updates)))}"
    try:
        controls.check(message.uuid, message.updates["value"])
    except Rejected as e:
        return str(e)
    return None


def screen_gizmo(message: Any) -> str | None:
    """Why a TransformControlsUpdateMessage is refused (non-finite, absurd position, zero quaternion), or None."""
    try:
        wxyz = [float(v) for v in message.wxyz]
        pos = [float(v) for v in message.position]
    except (TypeError, ValueError):
        return "the gizmo's pose is not numbers"
    if len(wxyz) != 4 or len(pos) != 3 or not all(math.isfinite(v) for v in wxyz + pos):
        return "the gizmo's pose is not finite"
    if max(abs(v) for v in pos) > MAX_GIZMO_POSITION_M or math.fsum(v * v for v in wxyz) < 1e-6:
        return "the gizmo's pose is out of range"
    return None


def screen_pointer(message: Any) -> str | None:
    """Why a ScenePointerMessage (a click in the main view) is refused: anything but a click or a rectangle with
    finite numbers, screen positions in 0..1 and a ray of finite numbers (or none), or None."""
    if message.event_type not in ("click", "rect-select"):
        return "unknown pointer event"
    try:
        pos = [(float(x), float(y)) for x, y in message.screen_pos]
        ray = [float(v) for v in (*(message.ray_origin or ()), *(message.ray_direction or ()))]
    except (TypeError, ValueError):
        return "the pointer event is not numbers"
    if not 1 <= len(pos) <= MAX_POINTER_POSITIONS or len(ray) not in (0, 6):
        return "the pointer event has the wrong shape"
    if not all(math.isfinite(v) and -1e-6 <= v <= 1 + 1e-6 for p in pos for v in p):
        return "the pointer's screen position is outside the view"
    if not all(math.isfinite(v) and abs(v) <= MAX_GIZMO_POSITION_M for v in ray):
        return "the pointer's ray is not finite"
    return None


def install_message_filter(server: Any, controls: Controls, on_reject: Callable[[int, str, str], None]) -> None:
    """Screen every message a client sends before viser's own dispatch sees it (so handlers viser registers later
    are screened too); ``on_reject(client_id, uuid, reason)`` is told of each refused GUI or gizmo update."""
    ws = getattr(server, "_websock_server", None)
    dispatch = getattr(ws, "_handle_incoming_message", None)
    if dispatch is None or not inspect.iscoroutinefunction(dispatch):
        raise GuardNotInstalled("viser's message dispatch was not found; refusing to serve unchecked")

    async def screened(client_id: Any, message: Any) -> None:
        if isinstance(message, _DROPPED):
            return
        why = None
        if isinstance(message, _messages.GuiUpdateMessage):
            why = screen_gui_update(controls, message)
        elif isinstance(message, _messages.TransformControlsUpdateMessage):
            why = screen_gizmo(message)
        elif isinstance(message, _messages.ScenePointerMessage):
            why = screen_pointer(message)
        elif isinstance(message, _messages.CommandTriggerMessage):
            try:
                controls.check_command(message.uuid)
            except Rejected as e:
                why = str(e)
        if why is not None:
            on_reject(client_id, getattr(message, "uuid", getattr(message, "name", "")), why)
            return
        await dispatch(client_id, message)

    ws._handle_incoming_message = screened
