"""The main loop every node runs (``trms_afc.ros.executor.spin_node``) and its shutdown."""

import os
import subprocess
import sys
import time

# A node that stops itself with SIGINT once spinning, in a fresh process; with HANG its
# destroy_node never returns, as the middleware's teardown once did.
_NODE = """
import os
import signal
import threading
import time
from rclpy.node import Node
from trms_afc.ros import executor
executor.TEARDOWN_TIMEOUT = 1.0
HANG = {hang}

class Stuck(Node):
    def destroy_node(self):
        if HANG:
            time.sleep(60.0)
        super().destroy_node()

def make():
    threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()
    return Stuck('stuck')

print('status', executor.spin_node(make, args=[]), flush=True)
"""


def test_a_node_stops_on_a_signal_with_status_0(fresh_python, ros_env):
    assert 'status 0' in fresh_python(_NODE.format(hang=False), timeout=60)


def test_a_shutdown_that_hangs_ends_at_its_deadline_with_the_stacks(ros_env):
    start = time.monotonic()
    done = subprocess.run([sys.executable, '-c', _NODE.format(hang=True)], env=dict(os.environ),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr[-2000:]
    assert time.monotonic() - start < 20.0      # not the 60 s of the hang
    assert 'status' not in done.stdout
    assert 'Timeout' in done.stderr and 'in destroy_node' in done.stderr, done.stderr[-2000:]
