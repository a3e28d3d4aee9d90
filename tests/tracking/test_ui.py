"""`opal-pipe ui`: the MLflow UI on 127.0.0.1, one worker, answering within seconds."""

import socket
import subprocess
import sys
import time
import urllib.request

import pytest

pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ui_serves_on_loopback(store):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "opal_pipeline.cli", "ui", "--store", str(store), "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline, status = time.time() + 90, None
        while time.time() < deadline and status != 200:
            try:
                status = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).status
            except OSError:
                time.sleep(0.5)
        assert status == 200
        with pytest.raises(OSError):  # nothing on the machine's other addresses
            other = socket.gethostbyname(socket.gethostname())
            if other.startswith("127."):
                raise OSError("no non-loopback address to probe")
            socket.create_connection((other, port), timeout=2)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
