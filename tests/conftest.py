"""Suite-wide: ROS discovery kept on this host, and no orphan process left behind.

Every process started under this test session inherits ``TAL_TEST_SESSION=<pytest pid>``; at
the end of the session (after a grace period for processes that are exiting) a process that
carries this tag and is still alive fails the session: a worker or helper whose parent died
(an orphan) or that nobody stopped."""
import os
import time
from pathlib import Path

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
SESSION_TAG = f"TAL_TEST_SESSION={os.getpid()}"
os.environ["TAL_TEST_SESSION"] = str(os.getpid())


def tagged_processes() -> list[tuple[int, str]]:
    """(pid, command line) of live processes (not zombies) started under this session, but
    not this process itself."""
    out = []
    me = os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        try:
            env = (d / "environ").read_bytes().split(b"\0")
            if SESSION_TAG.encode() not in env:
                continue
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            if fields[0] in ("Z", "X"):
                continue
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
            if "resource_tracker" in cmd and int(fields[1]) == me:
                continue  # multiprocessing's tracker of this process: it ends when pytest does
        except OSError:
            continue
        out.append((int(d.name), cmd))
    return out


def wait_no_tagged(timeout_s: float, allowed=()) -> list:
    t_end = time.monotonic() + timeout_s
    while True:
        left = [p for p in tagged_processes() if p[0] not in allowed]
        if not left or time.monotonic() > t_end:
            return left
        time.sleep(0.2)


@pytest.fixture(scope="session", autouse=True)
def no_orphan_processes():
    yield
    import multiprocessing as mp
    for c in mp.active_children():  # ours, still tracked: joined here if they are exiting
        c.join(3.0)
    left = wait_no_tagged(10.0)
    for pid, _ in left:  # do not leave them running on the host either
        try:
            os.kill(pid, 9)
        except OSError:
            pass
    assert not left, f"processes left running by the test session: {left}"
