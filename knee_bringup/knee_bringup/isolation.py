"""Where a run's ROS graph lives: its own DDS domain, discovery limited to this machine.

Two ``knee launch`` runs (or a run and any other ROS 2 graph) on one domain hear each other's
messages: a run's bag then holds another run's frames and its summary reports another knee
(issue 15).  So each run gets a communication island by default:

* a **ROS domain chosen free for the run** (:func:`lease_free_domain`): the lowest-contention
  domain in :data:`DOMAIN_POOL` that no other ``knee`` run on this machine holds (an exclusive
  ``flock`` on ``<tmp>/knee-ros-domains/domain-<N>.lock``, held for the life of the run and
  released by the kernel even if the run is killed) and on which no ROS participant is seen
  (a short discovery probe, :func:`knee_bringup.graph_monitor.domain_is_silent`); the domain of
  the user's own environment (``ROS_DOMAIN_ID``, default 0) is never taken, so a run never joins
  the user's other graphs;
* **discovery on this machine only** (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).

``--domain N`` puts the run on domain N (RViz or a logger listening there), ``--network subnet``
opens discovery to the subnet (another machine, real hardware).  The run records its
:class:`RunNetwork` in ``summary.json`` (``ros_network``) and in the bag's metadata
(``custom_data``).  Pure module (no rclpy); the probe is passed in.
"""
from __future__ import annotations

import errno
import fcntl
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

#: discovery ranges of ``--network`` -> ``ROS_AUTOMATIC_DISCOVERY_RANGE``.
NETWORKS: dict[str, str] = {'localhost': 'LOCALHOST', 'subnet': 'SUBNET'}
DEFAULT_NETWORK = 'localhost'
#: domains a run may be given: 1..101, the range ROS 2 documents as safe on Linux for every
#: participant count (ports below the ephemeral range).
DOMAIN_POOL: tuple[int, ...] = tuple(range(1, 102))
#: where the per-domain lock files live (shared by every user's runs on the machine).
LOCK_DIR = Path(tempfile.gettempdir()) / 'knee-ros-domains'
#: Fast DDS's variable naming an XML profile file.
PROFILES_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'


def monitor_profile() -> Path:
    """``config/fastdds_monitor.xml``: the launcher's own participants announce themselves every
    200 ms, so that strangers are discovered quickly (the file says why)."""
    from knee_bringup.graph import package_share
    return package_share('knee_bringup') / 'config' / 'fastdds_monitor.xml'


def set_launcher_environment(discovery_range: str) -> None:
    """This process's (the launcher's) own participants, the probe and the monitor: they look in
    the run's discovery range and use :func:`monitor_profile`, unless the user set a Fast DDS
    profile of their own.  (The run's nodes get :func:`child_environment`.)"""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range
    if not os.environ.get(PROFILES_VARIABLE) and monitor_profile().is_file():
        os.environ[PROFILES_VARIABLE] = str(monitor_profile())


def child_environment(env: dict[str, str]) -> dict[str, str]:
    """``env`` for the run's nodes: without the launcher's own monitor profile."""
    out = dict(env)
    if out.get(PROFILES_VARIABLE) == str(monitor_profile()):
        del out[PROFILES_VARIABLE]
    return out


def environment_domain(env: dict[str, str] | None = None) -> int:
    """The ROS domain of the environment (``ROS_DOMAIN_ID``, 0 when unset), as ``ros2`` uses it."""
    text = (os.environ if env is None else env).get('ROS_DOMAIN_ID', '').strip()
    try:
        return int(text) if text else 0
    except ValueError:
        raise ValueError(f'ROS_DOMAIN_ID={text!r}: not an integer domain id') from None


def check_domain(domain: int) -> int:
    """A valid ROS domain id (0..232, the range rmw accepts)."""
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= 232:
        raise ValueError(f'--domain {domain!r}: a ROS domain id is an integer in 0..232')
    return domain


@dataclass(frozen=True)
class RunNetwork:
    """The DDS island of a run: its domain and discovery range, and how the domain was chosen
    (``'free'``: leased by :func:`lease_free_domain`; ``'--domain'``: the user's)."""

    domain_id: int
    network: str = DEFAULT_NETWORK
    chosen: str = 'free'

    def __post_init__(self) -> None:
        check_domain(self.domain_id)
        if self.network not in NETWORKS:
            raise ValueError(f"--network {self.network!r}: one of {', '.join(NETWORKS)}")

    @property
    def discovery_range(self) -> str:
        """The ``ROS_AUTOMATIC_DISCOVERY_RANGE`` value."""
        return NETWORKS[self.network]

    def env(self) -> dict[str, str]:
        """The environment variables every process of the run gets."""
        return {'ROS_DOMAIN_ID': str(self.domain_id),
                'ROS_AUTOMATIC_DISCOVERY_RANGE': self.discovery_range}

    def as_dict(self) -> dict[str, object]:
        """``summary.json``'s ``ros_network``."""
        return {'domain_id': self.domain_id, 'discovery_range': self.discovery_range,
                'domain_chosen': self.chosen, 'namespace': '/'}

    def describe(self) -> str:
        how = 'chosen free for this run' if self.chosen == 'free' else 'given with --domain'
        return (f'ROS domain {self.domain_id} ({how}), discovery {self.discovery_range}')


class DomainLease:
    """An exclusive lock on one domain for the life of a run (:meth:`release`, or the process's
    end, frees it)."""

    def __init__(self, domain_id: int, handle: IO[str]) -> None:
        self.domain_id = domain_id
        self._handle: IO[str] | None = handle

    def release(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _try_lock(domain: int, lock_dir: Path) -> IO[str] | None:
    lock_dir.mkdir(mode=0o777, parents=True, exist_ok=True)
    path = lock_dir / f'domain-{domain}.lock'
    handle = open(path, 'a+', encoding='utf-8')
    try:
        os.chmod(path, 0o666)
    except OSError:
        pass                        # another user's file: still lockable
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        handle.close()
        if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            return None
        raise
    handle.seek(0)
    handle.truncate()
    handle.write(f'{os.getpid()}\n')
    handle.flush()
    return handle


def lease_free_domain(is_silent: Callable[[int], bool], exclude: Iterable[int] = (),
                      pool: Iterable[int] = DOMAIN_POOL, lock_dir: Path = LOCK_DIR,
                      start: int | None = None) -> DomainLease:
    """Lease a domain of ``pool`` that is not in ``exclude``, not locked by another run on this
    machine and on which ``is_silent(domain)`` sees no ROS participant.  The search starts at a
    pool position given by ``start`` (default: from the process id, so that runs started at the
    same moment try different domains first).  Raises ``RuntimeError`` if none is free."""
    skip = set(exclude)
    candidates = [d for d in pool if d not in skip]
    if not candidates:
        raise RuntimeError('no ROS domain left to choose from')
    offset = (os.getpid() if start is None else start) % len(candidates)
    for domain in candidates[offset:] + candidates[:offset]:
        handle = _try_lock(domain, lock_dir)
        if handle is None:
            continue                                   # another knee run holds it
        if is_silent(domain):
            return DomainLease(domain, handle)
        fcntl.flock(handle, fcntl.LOCK_UN)             # someone else's graph lives there
        handle.close()
    raise RuntimeError(f'no free ROS domain among {len(candidates)} (every one is locked by '
                       f'another run or has ROS participants); give one with --domain')
