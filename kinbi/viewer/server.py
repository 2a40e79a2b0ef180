"""Starting the viser server on exactly the address asked for.

viser silently moves on to the next port when the requested one is taken; a user who opens
``http://127.0.0.1:8080`` would then look at another program. :func:`start_server` checks
the port first and again after binding, and raises :class:`PortInUseError` naming it.
The default host is the loopback interface: other machines can connect only with an
explicit ``--host``.

A server started with a ``token`` (:func:`require_token`: ``kinbi view`` beyond loopback,
where its teleoperation and recording controls would reach the network) closes every
websocket whose URL lacks ``?token=TOKEN`` before sending it anything or reading anything
from it (close code 1008, policy violation). viser's client takes the websocket URL from
the page's ``?websocket=`` parameter, so :func:`viewer_url` is the address to open.
"""

from __future__ import annotations

import errno
import hmac
import secrets
import socket
from typing import TYPE_CHECKING
from urllib.parse import parse_qs, urlsplit

from kinbi.errors import KinbiError

if TYPE_CHECKING:
    import viser

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080


class PortInUseError(KinbiError, OSError):
    """The requested port is already bound by another program."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        super().__init__(f"port {port} on {host} is already in use; stop the program using it "
                         f"or choose another with --port")


def port_is_free(host: str, port: int) -> bool:
    """Whether a server could listen on ``host``:``port`` now (``SO_REUSEADDR`` set, as
    asyncio servers do, so connections lingering in TIME_WAIT do not count)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                return False
            raise KinbiError(f"cannot listen on {host}:{port} ({exc.strerror})") from None
    return True


def free_port(host: str = DEFAULT_HOST) -> int:
    """A port on ``host`` that is free now (for tests and scripts)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def new_token() -> str:
    """A URL-safe random token (128 bits)."""
    return secrets.token_urlsafe(16)


def viewer_url(host: str, port: int, token: str | None = None) -> str:
    """The address to open: ``http://host:port``, with a token the page parameter that
    makes viser's client connect its websocket with ``?token=``."""
    base = f"{host}:{port}"
    if token is None:
        return f"http://{base}"
    return f"http://{base}/?websocket=ws://{base}/?token={token}"


def url_token(path: str) -> str:
    """The ``token`` query parameter of a request path ('' if none)."""
    return parse_qs(urlsplit(path).query).get("token", [""])[0]


def require_token(server: viser.ViserServer, token: str) -> None:
    """Make ``server`` (a ``viser.ViserServer``) refuse websockets without ``token``.

    viser offers no public hook on the websocket handshake; this registers, first among its
    connection callbacks, one that reads the request of the new connection and closes it
    with code 1008 unless its URL carries the token (compared in constant time). Raises
    KinbiError where this viser version lacks the internals, rather than serving the
    network without the check.
    """
    ws = getattr(server, "_websock_server", None)
    live = getattr(ws, "_live_connections", None)
    callbacks = getattr(ws, "_client_connect_cb", None)
    if not isinstance(live, dict) or not isinstance(callbacks, list):
        raise KinbiError("this viser version gives kinbi no way to check a URL token; serve "
                         "the viewer on loopback (the default --host)")

    async def check(client: viser.ClientHandle) -> None:
        connection = live.get(client.client_id)
        if connection is None:
            return
        request = getattr(connection, "request", None)
        given = url_token(request.path) if request is not None else ""
        if not hmac.compare_digest(given.encode(), token.encode()):
            await connection.close(1008, "kinbi viewer: open the URL with its token")

    callbacks.insert(0, check)


def start_server(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, label: str = "kinbi",
                 token: str | None = None) -> viser.ViserServer:
    """A running ``viser.ViserServer`` bound to ``host``:``port`` exactly; with ``token``,
    websockets without it are refused (:func:`require_token`)."""
    import viser

    if not 0 < port < 65536:
        raise KinbiError(f"--port must be in 1 … 65535, got {port}")
    if not port_is_free(host, port):
        raise PortInUseError(host, port)
    server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    if server.get_port() != port:  # taken between the check and the bind
        server.stop()
        raise PortInUseError(host, port)
    if token is not None:
        try:
            require_token(server, token)
        except KinbiError:
            server.stop()
            raise
    return server
