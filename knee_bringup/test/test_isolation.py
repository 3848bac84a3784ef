"""Run isolation (knee_bringup.isolation): a free domain per run, never the environment's, a
lock per domain held for the run, the discovery range, and their validation."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from knee_bringup.isolation import (DOMAIN_POOL, RunNetwork, environment_domain,
                                    lease_free_domain)


def test_two_runs_get_two_domains_and_never_the_environments(tmp_path: Path) -> None:
    probed: list[int] = []

    def silent(domain: int) -> bool:
        probed.append(domain)
        return True
    a = lease_free_domain(silent, exclude={7}, lock_dir=tmp_path, start=6)
    b = lease_free_domain(silent, exclude={7}, lock_dir=tmp_path, start=6)
    assert a.domain_id != b.domain_id and 7 not in (a.domain_id, b.domain_id)
    assert a.domain_id in DOMAIN_POOL and b.domain_id in DOMAIN_POOL
    a.release()
    c = lease_free_domain(silent, exclude={7}, lock_dir=tmp_path, start=6)
    assert c.domain_id == a.domain_id                 # released: free again
    b.release()
    c.release()


def test_a_domain_with_participants_is_skipped(tmp_path: Path) -> None:
    busy = {1, 2}
    lease = lease_free_domain(lambda d: d not in busy, lock_dir=tmp_path, start=0)
    assert lease.domain_id == 3
    lease.release()
    with pytest.raises(RuntimeError, match='--domain'):
        lease_free_domain(lambda d: False, pool=(1, 2), lock_dir=tmp_path)


def test_the_lock_holds_across_processes_until_the_holder_ends(tmp_path: Path) -> None:
    """Another process (another knee launch) cannot take a held domain; when the holder dies,
    the kernel frees it."""
    holder = subprocess.Popen(
        [sys.executable, '-c',
         'import sys, time\n'
         'from pathlib import Path\n'
         'from knee_bringup.isolation import lease_free_domain\n'
         f'lease = lease_free_domain(lambda d: True, pool=(42,), lock_dir=Path({str(tmp_path)!r}))\n'
         'print(lease.domain_id, flush=True)\n'
         'time.sleep(60)\n'], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == '42'
        with pytest.raises(RuntimeError):
            lease_free_domain(lambda d: True, pool=(42,), lock_dir=tmp_path)
    finally:
        holder.kill()
        holder.wait()
    lease = lease_free_domain(lambda d: True, pool=(42,), lock_dir=tmp_path)
    assert lease.domain_id == 42
    lease.release()


def test_network_values_and_errors() -> None:
    net = RunNetwork(23)
    assert net.env() == {'ROS_DOMAIN_ID': '23', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    assert net.as_dict()['domain_id'] == 23 and net.as_dict()['discovery_range'] == 'LOCALHOST'
    assert RunNetwork(5, 'subnet', '--domain').discovery_range == 'SUBNET'
    with pytest.raises(ValueError, match='--domain'):
        RunNetwork(300)
    with pytest.raises(ValueError, match='--network'):
        RunNetwork(5, 'internet')
    assert environment_domain({}) == 0 and environment_domain({'ROS_DOMAIN_ID': '12'}) == 12
    with pytest.raises(ValueError, match='ROS_DOMAIN_ID'):
        environment_domain({'ROS_DOMAIN_ID': 'x'})


def test_launch_options_repeat_domain_and_network_reach_the_nodes(tmp_path: Path) -> None:
    """``--repeat N`` reaches the replay (repeat) and the controller's preview
    (reference_repeat); ``--domain`` / ``--network`` are checked before anything starts."""
    import argparse

    from knee_bringup.launcher import add_arguments, commands, make_plan

    def args(argv: list[str]) -> argparse.Namespace:
        parser = argparse.ArgumentParser()
        add_arguments(parser)
        return parser.parse_args(argv)
    plan = make_plan(args(['--repeat', '3', '--domain', '42', '--network', 'subnet', '--out',
                           str(tmp_path / 'r')]))
    assert (plan.domain, plan.network) == (42, 'subnet')
    argv = commands(plan)
    assert 'repeat:=3' in argv['mocap'] and 'reference_repeat:=3' in argv['controller']
    with pytest.raises(ValueError, match='--repeat'):
        make_plan(args(['--repeat', '0', '--out', str(tmp_path / 'a')]))
    with pytest.raises(ValueError, match='--domain'):
        make_plan(args(['--domain', '500', '--out', str(tmp_path / 'b')]))


def test_the_params_file_wins_over_what_the_launcher_sets(tmp_path: Path) -> None:
    """ROS gives ``-p`` precedence over parameter files: a value the launcher sets with ``-p``
    must be left out where ``--params`` sets it, so that the user's file is applied last."""
    import argparse

    from knee_bringup.launcher import add_arguments, commands, make_plan
    user = tmp_path / 'p.yaml'
    user.write_text('mocap_node:\n  ros__parameters:\n    wait_for_subscribers: 7\n'
                    'controller_node:\n  ros__parameters:\n    reference_file: ""\n')
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    plan = make_plan(parser.parse_args(['--params', str(user), '--out', str(tmp_path / 'r')]))
    argv = commands(plan)
    assert not any(a.startswith('wait_for_subscribers:=') for a in argv['mocap'])
    assert not any(a.startswith('reference_file:=') for a in argv['controller'])
    assert argv['mocap'][-2:] == ['--params-file', str(user.absolute())]
    assert any(a.startswith('lockstep:=') for a in argv['mocap'])      # the rest is still set
