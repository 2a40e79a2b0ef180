"""Starting the viser server on exactly the address asked for.

viser silently moves on to the next port when the requested one is taken; a user who opens
``http://127.0.0.1:8080`` would then look at another program. :func:`start_server` checks
the port first and again after binding, and raises :class:`PortInUseError` naming it.
The default host is the loopback interface: other machines can connect only with an
explicit ``--host``.
"""

from __future__ import annotations

import errno
import socket

from kinbi.errors import KinbiError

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


def start_server(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, label: str = "kinbi"):
    """A running ``viser.ViserServer`` bound to ``host``:``port`` exactly."""
    import viser

    if not 0 < port < 65536:
        raise KinbiError(f"--port must be in 1 … 65535, got {port}")
    if not port_is_free(host, port):
        raise PortInUseError(host, port)
    server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    if server.get_port() != port:  # taken between the check and the bind
        server.stop()
        raise PortInUseError(host, port)
    return server
