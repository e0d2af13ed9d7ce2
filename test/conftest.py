"""Shared pytest configuration and fixtures for robot_dynamics_ros.

The first block (between the ``run isolation`` rulers) keeps every test run to itself:

* The suite refuses to run (exit status 2, before collection) unless DDS discovery is
  confined to this machine: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and an explicit
  integer ``ROS_DOMAIN_ID`` (``make test`` and ``.ci/run`` export both).
* That ``ROS_DOMAIN_ID`` is the caller's domain (the Makefile's default 77, a user's shell,
  ``make demo``): the run does not use it. It takes a domain id of its own from
  ``ROS_TEST_DOMAIN_POOL`` (default ``30-101``, never the caller's id), holding an exclusive
  ``flock`` on ``/tmp/ros-test-domains/<id>.lock`` for its whole life, and skipping ids whose
  DDS ports are bound by a process outside the protocol. ``os.environ['ROS_DOMAIN_ID']`` is
  replaced before any test module is imported, so in-process contexts and every subprocess
  use it. ``ROS_TEST_DOMAIN_ID=<n>`` pins the id instead (e.g. to watch a run with ``ros2``);
  a pinned run is one process (no ``-n``: xdist workers would share the domain) and the only
  one on that id, else it refuses to start (status 2).
* ``ROS_HOME`` and ``ROS_LOG_DIR`` point into a temporary directory (removed after a passing
  run, kept and named in the summary otherwise): no ``~/.ros/log``, no writable home needed.
* :func:`ros_namespace` gives a test a namespace of its own for its nodes and topics.
"""

# ============================== run isolation (issue 16) ==============================
import atexit
import fcntl
import itertools
import os
from pathlib import Path
import shutil
import socket
import sys
import tempfile

import pytest

_REQUIRED_RANGE = 'LOCALHOST'
#: Domain ids a run may take. Fast DDS ports are 7400 + 250·domain + offsets (participant p:
#: unicast 7410 + 2p and 7411 + 2p); up to 101 they stay below Linux's ephemeral range
#: (32768-60999), so no client socket of another program can sit on them.
DEFAULT_DOMAIN_POOL = '30-101'
#: Machine-wide (not $TMPDIR, which differs between sessions): every run must see the same locks.
_LOCK_DIRECTORY = Path(os.environ.get('ROS_TEST_LOCK_DIR', '/tmp/ros-test-domains'))
#: Participants (per domain) whose unicast discovery ports are probed to see a domain in use.
_PROBED_PARTICIPANTS = 4


def _check_ros_network_env() -> str | None:
    """Return why the ROS network environment is unsafe, or None if it is fine."""
    discovery = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    domain = os.environ.get('ROS_DOMAIN_ID')
    if discovery != _REQUIRED_RANGE:
        return (
            f'ROS_AUTOMATIC_DISCOVERY_RANGE is {discovery!r}, must be {_REQUIRED_RANGE!r}'
        )
    if domain is None or not domain.strip():
        return 'ROS_DOMAIN_ID is unset'
    if not domain.strip().isdigit():
        return f'ROS_DOMAIN_ID is {domain!r}, must be an integer'
    return None


def parse_domain_pool(text: str) -> list[int]:
    """Domain ids of a pool written ``'30-101'`` or ``'30-40,50,60-70'`` (each 0..232)."""
    ids: list[int] = []
    for part in filter(None, (piece.strip() for piece in text.split(','))):
        first, _, last = part.partition('-')
        low, high = int(first), int(last or first)
        if not 0 <= low <= high <= 232:
            raise ValueError(f'domain ids must be 0..232, got {part!r}')
        ids.extend(range(low, high + 1))
    return ids


def domain_ports_in_use(domain: int) -> bool:
    """True when a DDS unicast discovery port of ``domain`` is bound on this machine.

    Fast DDS binds 7410 + 250·domain + 2p (metatraffic) for participant p, without sharing it;
    a bind that fails means another process (outside the lock protocol) works on that domain.
    """
    for participant in range(_PROBED_PARTICIPANTS):
        port = 7410 + 250 * domain + 2 * participant
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(('127.0.0.1', port))
            except OSError:
                return True
    return False


def _ensure_lock_directory() -> None:
    """Create :data:`_LOCK_DIRECTORY` writable by every user (sticky, like /tmp) if missing."""
    if not _LOCK_DIRECTORY.is_dir():
        _LOCK_DIRECTORY.mkdir(parents=True, exist_ok=True)
        try:  # shared by every user's runs, like /tmp itself
            _LOCK_DIRECTORY.chmod(0o1777)
        except OSError:
            pass


def _try_lock(domain: int):
    """Open and exclusively lock the domain's lock file; the open file, or None if taken."""
    _ensure_lock_directory()
    handle = open(_LOCK_DIRECTORY / f'{domain}.lock', 'a+')  # noqa: SIM115 - held for the run
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(f'{os.getpid()} {" ".join(sys.argv)}\n')
    handle.flush()
    return handle


def claim_domain(pool: list[int], avoid: set[int], start: int) -> tuple[int, object]:
    """Lock the first free id of ``pool`` (not in ``avoid``), scanning from index ``start``.

    :return: ``(domain id, lock file)``; the lock lasts while the file stays open.
    :raises RuntimeError: every id of the pool is taken.
    """
    candidates = [domain for domain in pool if domain not in avoid]
    for offset in range(len(candidates)):
        domain = candidates[(start + offset) % len(candidates)]
        handle = _try_lock(domain)
        if handle is None:
            continue
        if domain_ports_in_use(domain):  # a process that does not take the lock
            handle.close()
            continue
        return domain, handle
    raise RuntimeError(f'no free ROS domain id in {pool[0]}..{pool[-1]} (all locked or in use)')


def _isolate_run() -> tuple[dict[str, str], object]:
    """Choose this run's domain id and ROS log directory; export both (see module doc).

    :return: what was chosen (for the report header) and the open lock file.
    """
    callers_domain = os.environ['ROS_DOMAIN_ID'].strip()
    pinned = os.environ.get('ROS_TEST_DOMAIN_ID', '').strip()
    pool = parse_domain_pool(os.environ.get('ROS_TEST_DOMAIN_POOL', DEFAULT_DOMAIN_POOL))
    if pinned:
        domain, lock = int(pinned), _try_lock(int(pinned))
    else:  # start where the pid says: concurrent runs rarely contend for the same lock
        domain, lock = claim_domain(pool, {int(callers_domain)}, os.getpid())
    ros_home = Path(tempfile.mkdtemp(prefix=f'ros-test-home-{domain}-'))
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_HOME=str(ros_home),
                      ROS_LOG_DIR=str(ros_home / 'log'))
    return {'callers_domain': callers_domain, 'domain': str(domain),
            'pinned': pinned, 'ros_home': str(ros_home)}, lock


_PROBLEM = _check_ros_network_env()  # evaluated when pytest imports this conftest
# The lock file stays open (so locked) until this process exits.
RUN, _DOMAIN_LOCK = _isolate_run() if _PROBLEM is None else ({}, None)


def pytest_configure(config):
    """Stop the whole run (exit status 2) before collection if DDS could leave the host.

    A bare ``pytest.exit`` at import time would be reported as a conftest import error
    (exit status 4); from this hook pytest honours the return code.
    """
    if _PROBLEM is not None:
        pytest.exit(
            f'refusing to run: {_PROBLEM}. DDS traffic must stay on this machine; run '
            '`make test`, or export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and '
            'ROS_DOMAIN_ID=<n>.',
            returncode=2,
        )
    if RUN and RUN['pinned']:
        # Two runs (or two xdist workers of one) on one domain see each other's nodes: a
        # lifecycle test then talks to the other worker's node. Refuse instead of failing.
        single = 'TEST_JOBS=1, which `make test` then chooses by itself'
        pinned = f"refusing to run: ROS_TEST_DOMAIN_ID={RUN['pinned']}"
        if getattr(config.option, 'numprocesses', None) \
                and not os.environ.get('PYTEST_XDIST_WORKER'):
            pytest.exit(f'{pinned} pins one domain, which pytest-xdist workers would share: '
                        f'run without -n ({single})', returncode=2)
        if _DOMAIN_LOCK is None:
            pytest.exit(f'{pinned} is in use by another test process (another run, or '
                        f'another worker of this one: a pinned domain takes {single})',
                        returncode=2)


def pytest_report_header(config):
    """Say which domain id and log directory this run uses."""
    if not RUN:
        return None
    if RUN['pinned']:
        how = 'pinned by ROS_TEST_DOMAIN_ID'
    else:
        how = f"locked for this run; the caller's {RUN['callers_domain']} is not used"
    return f"ROS_DOMAIN_ID={RUN['domain']} ({how}), ROS_HOME={RUN['ros_home']}"


def pytest_sessionfinish(session, exitstatus):
    """Remove the run's ROS logs after a passing run; keep them to read after a failure."""
    if not RUN:
        return
    if exitstatus == 0:
        shutil.rmtree(RUN['ros_home'], ignore_errors=True)
    else:
        atexit.register(print, f"ROS logs of this run: {RUN['ros_home']}")


_namespaces = itertools.count(1)


@pytest.fixture
def ros_namespace() -> str:
    """A namespace no other test of any run uses, e.g. ``/t12345_7`` (pid, test counter).

    Give it to nodes (``namespace=``, ``-r __ns:=``): their relative and private topics
    (``joint_states``, ``~/gravity``) then cannot meet another test's.
    """
    return f'/t{os.getpid()}_{next(_namespaces)}'
# ======================================================================================


# ============================ machine load (issues 11, 12) ============================
#: Held around the tests marked ``saturates_machine`` (exclusive) and ``needs_spare_cpu``
#: (shared), by every run of this machine (the same directory as the domain locks).
_LOAD_LOCK = _LOCK_DIRECTORY / 'machine-load.lock'


@pytest.fixture(autouse=True)
def _machine_load_lock(request):
    """Keep a test that saturates both cores away from a test that needs a spare one.

    A ``saturates_machine`` test (a 200 MB request through DDS, a 16 MB joint_states) takes
    both cores of the CI machine for seconds; a ``needs_spare_cpu`` test asserts what share
    of a stream a node answers. On the other xdist worker, the second was starved by the
    first: the hostile-peer stream test lost 25 good messages in a row (the node took nothing
    for 0.38 s) while the 10⁶-point tests ran, and passed alone. Only short tests may be of
    the first kind: the wait for the lock counts toward the waiting test's timeout (the
    minutes-long ``ros2`` CLI and launch tests are not marked). A ``flock`` on
    :data:`_LOAD_LOCK`: exclusive for the first kind, shared for the second; other tests run
    beside either. Taken before the test's own fixtures start any node (autouse).
    """
    exclusive = request.node.get_closest_marker('saturates_machine') is not None
    if not exclusive and request.node.get_closest_marker('needs_spare_cpu') is None:
        yield
        return
    _ensure_lock_directory()
    # Read-only is enough for flock, and works on a file another user created.
    descriptor = os.open(_LOAD_LOCK, os.O_RDONLY | os.O_CREAT, 0o666)
    try:
        if os.fstat(descriptor).st_uid == os.getuid():
            os.fchmod(descriptor, 0o666)  # whatever the umask: other users' runs open it too
        fcntl.flock(descriptor, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        os.close(descriptor)  # releases the lock
# ======================================================================================


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for subprocesses: a copy of os.environ with the ROS network pinned.

    Contains ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, the ``ROS_DOMAIN_ID`` of this
    test run, its ``ROS_HOME``/``ROS_LOG_DIR`` and ``PYTHONUNBUFFERED=1``.  Tests may modify
    the returned dict freely.
    """
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = _REQUIRED_RANGE
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    env['PYTHONUNBUFFERED'] = '1'
    return env


@pytest.fixture
def venv_bin() -> Path:
    """Directory holding the console scripts of the running interpreter (``.venv/bin``)."""
    return Path(sys.executable).parent


@pytest.fixture
def ros_context():
    """Yield a fresh, initialised ``rclpy.Context``; shut it down afterwards.

    rclpy is imported here, lazily, so that tests of the pure dynamics core never
    import it.  Pass it on: ``rclpy.create_node('n', context=ros_context)`` and
    ``SingleThreadedExecutor(context=ros_context)``.
    """
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def ros_rig(ros_context):
    """Factory of :class:`ros_test_utils.RosRig` (or subclass) objects, closed after the test.

    ``ros_rig(*arguments, rig_type=RosRig, **keywords)`` builds
    ``rig_type(ros_context, *arguments, **keywords)``: the test's context comes first, e.g.
    ``ros_rig(ros_test_utils.dynamics_node(ros_context, robot="ur5"), "probe")``.
    """
    import ros_test_utils

    made = []

    def make(*arguments, rig_type=ros_test_utils.RosRig, **keywords):
        rig = rig_type(ros_context, *arguments, **keywords)
        made.append(rig)
        return rig

    yield make
    for rig in reversed(made):
        rig.close()
