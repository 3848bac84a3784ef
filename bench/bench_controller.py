"""Controller benchmark: MPC solve time per step, RTI vs a plain casadi + ipopt solve.

Runs the orthosis-mode closed loop of ``knee simulate`` (``closed_loop.build_loop``, the one loop
engine) on vicon-pig-walk (bundled PiG_Motion3_FF.c3d, left knee) with the controller's default
parameters (100 Hz, horizon 20), timing every real-time-iteration step
(``knee_orthosis_ctrl.mpc.Mpc``, compiled linearisation and condensing, qpOASES).  Then, in the
same run, the same optimal control problem (``IpoptMpc``: nonlinear multiple shooting, ipopt,
warm-started from its previous solution) is solved at every state the closed loop visited, with
the same reference window and last command.  Prints median and p99 of both, their ratio, the
first-move agreement, and the machine (CPU, cores, load) - timings on a shared machine are only
comparable within one run.

    .venv/bin/python bench/bench_controller.py [--mode orthosis|healthy] [--steps N]
"""
from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from machine import describe


def machine() -> str:
    return describe({'casadi': ca.__version__})


def stats(ms: np.ndarray) -> str:
    return (f'median {np.median(ms):7.3f} ms   p99 {np.percentile(ms, 99):7.3f} ms   '
            f'max {np.max(ms):7.3f} ms   (n = {ms.size})')


def main() -> int:
    from knee_orthosis_ctrl.closed_loop import LoopStep, build_loop
    from knee_orthosis_ctrl.mpc import IpoptMpc
    from knee_orthosis_ctrl.simulate_cli import _default_input

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--mode', choices=('orthosis', 'healthy'), default='orthosis')
    ap.add_argument('--steps', type=int, default=0, help='limit the steps (0: the whole file)')
    ap.add_argument('--params', default=None, help='controller parameters YAML (overrides)')
    ap.add_argument('--ipopt-samples', type=int, default=12,
                    help='visited states the ipopt baseline solves (evenly spaced; each takes '
                         'seconds on the orthosis model; 0: RTI only)')
    args = ap.parse_args()

    print('machine:', machine())
    t_build = time.perf_counter()
    # the closed loop of `knee simulate` (recording, plant, controller, the one loop engine)
    setup = build_loop(args.mode, _default_input(), 'left', params_path=args.params)
    params, loop = setup.params, setup.loop
    ref, ctrl, model = loop.reference, loop.controller, loop.controller.model
    print(f'problem: {args.mode} mode, rate {params.rate_hz:g} Hz, horizon {params.horizon_steps} '
          f'steps, linearisation every {params.linearisation_stride} nodes, QP {params.qp_solver}')
    print(f'closed loop built (recording, plant, RTI controller; incl. C compilation or cache '
          f'load) in '
          f'{time.perf_counter() - t_build:.1f} s')
    n = setup.n_steps if args.steps <= 0 else min(args.steps, setup.n_steps)
    visited = []
    rti_ms = []

    def timed(s: LoopStep) -> None:
        """Keep the step's solve time and what the ipopt baseline needs to solve it again."""
        step = s.control
        if not step.result.ok:
            print(f'  RTI step {s.k} failed: {step.result.status}')
        rti_ms.append(step.result.solve_time_s * 1e3)
        assert step.x is not None, 'the loop offers the state before each step'
        visited.append((s.t, step.x.copy(), step.u_prev, step.result.u))

    loop.run(n, timed)
    rti = np.array(rti_ms)
    print(f'RTI MPC (this package)   : {stats(rti)}', flush=True)
    if args.ipopt_samples <= 0:
        return 0

    t_build = time.perf_counter()
    nlp = IpoptMpc(model, params)
    print(f'ipopt NLP built in {time.perf_counter() - t_build:.1f} s')
    ip_ms, agree, ip_fail = [], [], 0
    picks = np.unique(np.linspace(0, len(visited) - 1, max(1, args.ipopt_samples)).astype(int))
    for i in picks:
        t, x, u_prev, u_rti = visited[i]
        window = ref.window(t, params.horizon_steps, params.dt_s)
        nlp.reset()                 # samples are far apart: start from the rollout each time
        t0 = time.perf_counter()
        r = nlp.solve(x, window, u_prev=u_prev)
        ip_ms.append((time.perf_counter() - t0) * 1e3)
        ip_fail += not r.ok
        if r.ok:
            agree.append(abs(r.u - u_rti))
    ip = np.array(ip_ms)
    du_step = ctrl.limits.du_max_m_s * params.dt_s
    print(f'RTI at the same samples  : {stats(rti[picks])}')
    print(f'casadi + ipopt (nlpsol)  : {stats(ip)}   failures {ip_fail}')
    print(f'ratio ipopt / RTI        : median {np.median(ip) / np.median(rti):8.1f} x   '
          f'p99 {np.percentile(ip, 99) / np.percentile(rti, 99):8.1f} x')
    agree_arr = np.array(agree)
    print(f'first move |u_RTI - u_ipopt|: median {np.median(agree_arr) * 1e6:.1f} um, p95 '
          f'{np.percentile(agree_arr, 95) * 1e6:.1f} um (speed limit per step '
          f'{du_step * 1e6:.0f} um)')
    print(f'target p99 <= 1 ms: {"met" if np.percentile(rti, 99) <= 1.0 else "NOT met"} '
          f'(p99 {np.percentile(rti, 99):.3f} ms)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
