"""What the OpenIGTLink tests share: a pyigtl server to run in another process (the peer PLUS or Slicer would
be), a free local port, and polling a condition with a timeout."""

import socket
import textwrap
import time

SERVER_PEER = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    import pyigtl
    port, duration = int(sys.argv[1]), float(sys.argv[2])
    poses = {k: np.array(v) for k, v in json.loads(sys.argv[3]).items()}
    s = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    t0 = time.time()
    while not s.is_connected() and time.time() - t0 < 15:
        time.sleep(0.01)
    print("connected", flush=True)
    t1 = time.time()
    while time.time() - t1 < duration:
        for name, m in poses.items():
            s.send_message(pyigtl.TransformMessage(m, device_name=name), wait=False)
        time.sleep(1 / 30)
    s.stop()
""")
"""python -c SERVER_PEER PORT DURATION_S POSES_JSON: serves on 127.0.0.1:PORT, waits (15 s at most) for a client,
prints "connected", streams the TRANSFORMs {device name: 4x4} at 30 Hz for DURATION_S, then stops."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(cond, timeout: float = 15.0, poll_s: float = 0.01) -> bool:
    """Poll ``cond()`` until it is true (True) or ``timeout`` seconds pass (False)."""
    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout:
            return False
        time.sleep(poll_s)
    return True
