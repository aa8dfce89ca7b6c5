"""A peer that is no Dask scheduler as ``--dask`` (issue 20, row 11): a clear connection error, exit 2.

Dask's client reads the first 8 bytes of a peer as the length of its handshake and allocates that; an HTTP
server's ``HTTP/1.1`` made it a MemoryError of 3.07 EiB. The servers here are threads on the loopback.
"""

from __future__ import annotations

import socket
import threading

import pytest

from cosim.sweep import probe_dask_scheduler
from cosim.sweep_config import SweepError


def _server(reply: bytes | None, close: bool = False):
    """A loopback TCP server that sends ``reply`` to every connection (None: sends nothing), then closes it if
    ``close``; its port."""
    srv = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve():
        srv.settimeout(0.1)
        conns = []
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except TimeoutError:
                continue
            conns.append(conn)
            if reply is not None:
                conn.sendall(reply)
            if close:
                conn.close()
        for c in conns:
            c.close()
        srv.close()

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    return srv.getsockname()[1], stop, t


@pytest.fixture
def server():
    started = []

    def start(reply, close=False):
        port, stop, t = _server(reply, close)
        started.append((stop, t))
        return port

    yield start
    for stop, t in started:
        stop.set()
        t.join()


def test_an_http_server_is_not_a_dask_scheduler(server):
    port = server(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
    with pytest.raises(SweepError, match=r"not a Dask scheduler: its first bytes b'HTTP/1.1' are no Dask handshake"):
        probe_dask_scheduler(f"tcp://127.0.0.1:{port}")


def test_a_silent_peer_is_not_a_dask_scheduler(server):
    port = server(None)
    with pytest.raises(SweepError, match=r"it sent no handshake within 0.1 s"):
        probe_dask_scheduler(f"tcp://127.0.0.1:{port}", timeout_s=0.1)


def test_a_peer_that_closes_at_once(server):
    port = server(b"xy", close=True)
    with pytest.raises(SweepError, match=r"closed the connection after b'xy'"):
        probe_dask_scheduler(f"127.0.0.1:{port}")


def test_nothing_listening_and_a_bad_address():
    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]  # free once closed
    with pytest.raises(SweepError, match="cannot reach the scheduler"):
        probe_dask_scheduler(f"tcp://127.0.0.1:{port}")
    with pytest.raises(SweepError, match="expected 'local' or tcp://HOST:PORT"):
        probe_dask_scheduler("tcp://127.0.0.1:http")


def test_a_plausible_handshake_passes(server):
    port = server((200).to_bytes(8, "little") + b"x" * 200)
    probe_dask_scheduler(f"tcp://127.0.0.1:{port}")


@pytest.mark.slow
def test_cli_sweep_against_an_http_server_is_a_usage_error(server, tmp_path, capsys):
    from cosim.cli import main

    port = server(b"HTTP/1.1 400 Bad Request\r\n\r\n")
    code = main(["sweep", "sampling_robustness", "--runs", "1", "--dask", f"tcp://127.0.0.1:{port}",
                 "--out", str(tmp_path / "out"), "--no-plots", "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2, err
    assert "not a Dask scheduler" in err and "internal error" not in err
