"""Shared fixtures: the sartwin binary built by `cargo build --release`."""
import os
import pathlib
import socket

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def sartwin():
    exe = ROOT / "target" / "release" / "sartwin"
    assert exe.exists(), f"{exe} missing: run `cargo build --release` first"
    return str(exe)


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


os.environ.setdefault("MAVLINK20", "1")
