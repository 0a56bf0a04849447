"""
Shared fixtures: ROS isolation for tests that start nodes.

Each test that asks for ``ros_env`` gets its own ROS_DOMAIN_ID (a random base per session,
then one more per test, within the 1-101 range that is safe on Linux), a unique namespace
(so even a domain shared with another test run on this machine cannot cross-talk),
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_HOME / ROS_LOG_DIR in a temporary directory.
The variables are set in ``os.environ`` (children started with it inherit them).
``ros_context`` adds an initialised rclpy Context on that domain, shut down afterwards.
``fresh_python`` runs code in a new interpreter (what a module does at import, a first call);
``thread_deaths`` collects the exceptions that end threads during a test.
"""

import itertools
import os
import random
import subprocess
import sys
import threading
import time

import pytest

DOMAIN_IDS = 101
ROS_FIXTURES = {'ros_env', 'ros_context', 'harness'}
# Modules whose tests start processes, and tests that take more than a few seconds.
MULTIPROCESS = {'test_bringup', 'test_fault_matrix', 'test_identify', 'test_integration',
                'test_live', 'test_node_parameters', 'test_plot', 'test_recorder',
                'test_remote_telemetry', 'test_shutdown_stress', 'test_benchmarks'}
SLOW = {'test_integration', 'test_shutdown_stress', 'test_benchmarks', 'test_bringup',
        'test_identify', 'test_identification', 'test_experiments', 'test_fault_matrix',
        'test_remote_telemetry', 'test_firmware'}


def pytest_collection_modifyitems(config, items):
    """Mark tests ``ros`` (they start nodes), ``multiprocess`` and ``slow`` (see setup.cfg)."""
    for item in items:
        module = item.module.__name__.rsplit('.', 1)[-1]
        if ROS_FIXTURES & set(getattr(item, 'fixturenames', ())):
            item.add_marker(pytest.mark.ros)
        if module in MULTIPROCESS:
            item.add_marker(pytest.mark.multiprocess)
        if module in SLOW:
            item.add_marker(pytest.mark.slow)


_domain_counter = itertools.count(random.SystemRandom().randrange(DOMAIN_IDS))
_namespace_counter = itertools.count()


class RosEnv:
    """What a test's ROS isolation consists of."""

    def __init__(self, domain_id: int, namespace: str, home: str):
        self.domain_id = domain_id
        self.namespace = namespace
        self.home = home


@pytest.fixture(scope='session')
def ros_home(tmp_path_factory):
    """One ROS_HOME / ROS_LOG_DIR per session (rclpy initialises logging once a process)."""
    return tmp_path_factory.mktemp('ros_home')


@pytest.fixture
def ros_env(ros_home, monkeypatch):
    """Isolate this test's ROS traffic: domain id, namespace, discovery range, log dirs."""
    domain_id = 1 + next(_domain_counter) % DOMAIN_IDS
    namespace = f'/t{os.getpid()}_{next(_namespace_counter)}'
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)
    monkeypatch.setenv('ROS_HOME', str(ros_home))
    monkeypatch.setenv('ROS_LOG_DIR', str(ros_home / 'log'))
    monkeypatch.setenv('PYTHONUNBUFFERED', '1')
    monkeypatch.setenv('MPLBACKEND', 'Agg')
    return RosEnv(domain_id, namespace, str(ros_home))


@pytest.fixture
def ros_context(ros_env):
    """Yield an initialised rclpy Context on this test's domain."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=ros_env.domain_id)
    yield context
    rclpy.try_shutdown(context=context)


def spin_until(executor, predicate, timeout: float = 5.0) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` s pass; return it."""
    from trms_afc.ros.executor import spin
    deadline = time.monotonic() + timeout
    spin(executor, until=lambda: predicate() or time.monotonic() > deadline, slice_sec=0.02)
    return bool(predicate())


class Harness:
    """Nodes under test plus a ``probe`` node, all on one executor of the test's context."""

    def __init__(self, context, namespace: str):
        import rclpy
        from trms_afc.ros.executor import make_executor
        self.context = context
        self.namespace = namespace
        self.executor = make_executor(context)
        self.nodes = []
        self.probe = self.add(rclpy.create_node('probe', context=context, namespace=namespace))

    def add(self, node):
        """Spin ``node`` too, and destroy it at the end of the test."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def spin_until(self, predicate, timeout: float = 5.0) -> bool:
        """Spin until ``predicate()`` holds (or ``timeout`` s); return it."""
        return spin_until(self.executor, predicate, timeout)

    def call(self, srv_type, name: str, request, timeout: float = 5.0):
        """Call service ``name`` (relative to the namespace) from the probe; return the answer."""
        client = self.probe.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), f'no service {name}'
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), f'no answer from {name}'
        return future.result()

    def close(self) -> None:
        """Destroy every node."""
        for node in reversed(self.nodes):
            node.destroy_node()


@pytest.fixture
def harness(ros_context, ros_env):
    """Yield a ``Harness`` in the test's context and namespace."""
    h = Harness(ros_context, ros_env.namespace)
    yield h
    h.close()


@pytest.fixture
def fresh_python():
    """
    Return ``run(code, env=None, timeout=600)``: ``code`` in a new interpreter; its stdout.

    The process must exit 0 (else the assertion shows the end of its stderr); ``env`` is
    this process' environment unless given.
    """
    def run(code: str, env: dict = None, timeout: float = 600.0) -> str:
        done = subprocess.run([sys.executable, '-c', code],
                              env=dict(os.environ) if env is None else env,
                              capture_output=True, text=True, timeout=timeout)
        assert done.returncode == 0, done.stderr[-3000:]
        return done.stdout
    return run


@pytest.fixture
def thread_deaths(monkeypatch):
    """
    Return the list of exceptions that end a thread during the test, in order.

    For tests of a thread that must die showing why (its traceback goes to the log): the
    exception is asserted on instead of printed.
    """
    deaths = []
    monkeypatch.setattr(threading, 'excepthook', lambda args: deaths.append(args.exc_value))
    return deaths
