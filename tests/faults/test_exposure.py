"""Nothing opal-pipe starts listens beyond the loopback interface (Ray's servers included)."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow
LOOPBACK = ("127.0.0.1", "::1", "::ffff:127.0.0.1")


def _descendants(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                ppid = int(open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    found, stack = set(), [root]
    while stack:
        pid = stack.pop()
        if pid not in found:
            found.add(pid)
            stack.extend(children.get(pid, []))
    return found


def _hex_to_ip(text: str) -> str:
    raw = bytes.fromhex(text)
    if len(raw) == 4:
        return ".".join(str(b) for b in raw[::-1])
    words = [raw[i:i + 4][::-1].hex() for i in range(0, 16, 4)]
    full = "".join(words)
    if full == "0" * 31 + "1":
        return "::1"
    if full.startswith("0" * 20 + "ffff"):
        return "::ffff:" + ".".join(str(int(full[i:i + 2], 16)) for i in range(24, 32, 2))
    return full


def _listening(pids: set[int]) -> list[tuple[int, str, int]]:
    inodes = {}
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes[target[8:-1]] = pid
        except OSError:
            continue
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in open(table).read().splitlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:  # LISTEN
                address, port = cols[1].split(":")
                found.append((inodes[cols[9]], _hex_to_ip(address), int(port, 16)))
    return found


def test_sweep_listens_on_loopback_only(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "opal_pipeline.cli", "sweep", str(ROOT / "workflows/tiny.yaml"),
                             "--store", str(tmp_path / "store")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seen: set[tuple[str, int]] = set()
    try:
        deadline = time.time() + 240
        while proc.poll() is None and time.time() < deadline:
            for _, address, port in _listening(_descendants(proc.pid)):
                seen.add((address, port))
            time.sleep(0.5)
    finally:
        proc.kill()
        proc.wait()
    assert seen, "the sweep (Ray) opened no listening socket: the check saw nothing"
    exposed = sorted(s for s in seen if s[0] not in LOOPBACK)
    assert not exposed, f"listening beyond loopback: {exposed}"
