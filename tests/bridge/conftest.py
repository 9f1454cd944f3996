import json
import socket

import pytest

zenoh = pytest.importorskip("zenoh")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def peer_config(listen: int | None = None, connect: int | None = None, mode: str = "peer"):
    """A zenoh peer (or `mode`: client, router) on loopback only: explicit endpoints, multicast scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{listen}"]))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{connect}"]))
    return conf


@pytest.fixture()
def loopback():
    """(free_port, peer_config) for a test: zenoh on 127.0.0.1 only."""
    return free_port, peer_config
