"""An exposed viewer (a token set) refuses websockets without the token in their URL before
sending them anything; with the token the scene streams as usual."""

import asyncio

import pytest
import viser
import websockets
from websockets.asyncio.client import connect

from kinbi.viewer.server import free_port, new_token, start_server, url_token, viewer_url


async def _first_message(url: str) -> tuple[str, object]:
    """('message', bytes) of the first message received, or ('closed', close code)."""
    async with connect(url, subprotocols=[f"viser-v{viser.__version__}"],
                       open_timeout=10) as ws:
        try:
            return "message", await asyncio.wait_for(ws.recv(), timeout=10)
        except websockets.exceptions.ConnectionClosed as exc:
            return "closed", exc.rcvd.code if exc.rcvd else None


@pytest.fixture(scope="module")
def guarded():
    token = new_token()
    port = free_port()
    server = start_server("127.0.0.1", port, token=token)
    server.scene.add_frame("/probe")  # something to stream
    yield port, token
    server.stop()


@pytest.mark.parametrize("query", ["", "?token=", "?token=wrong", "?tok=RIGHT"])
def test_websockets_without_the_token_are_closed_unserved(guarded, query):
    port, token = guarded
    query = query.replace("RIGHT", token)
    kind, what = asyncio.run(_first_message(f"ws://127.0.0.1:{port}/{query}"))
    assert (kind, what) == ("closed", 1008)


def test_the_token_url_streams_the_scene(guarded):
    port, token = guarded
    kind, what = asyncio.run(_first_message(f"ws://127.0.0.1:{port}/?token={token}"))
    assert kind == "message" and len(what) > 0
    open_port = free_port()
    server = start_server("127.0.0.1", open_port)  # loopback, no token: no check
    try:
        kind, _ = asyncio.run(_first_message(f"ws://127.0.0.1:{open_port}/?token=wrong"))
        assert kind == "message"
    finally:
        server.stop()
    url = viewer_url("10.0.0.5", 8080, token)
    assert url == f"http://10.0.0.5:8080/?websocket=ws://10.0.0.5:8080/?token={token}"
    assert url_token(url.split("websocket=")[1].split("8080", 1)[1]) == token
    assert viewer_url("127.0.0.1", 8080) == "http://127.0.0.1:8080"
