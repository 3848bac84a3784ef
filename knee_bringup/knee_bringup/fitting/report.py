"""Fitting-study outputs: ranked table (CSV), Pareto plot (PNG), plain-words report (markdown).

Pure core module (no rclpy); matplotlib with the Agg backend.  docs/fitting.md shows how to read
each file.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

from knee_bringup.fitting.design import Design, DesignError, DesignSpace  # noqa: E402
from knee_bringup.fitting.metrics import (CAPILLARY_CLOSING_PRESSURE_PA, DISCOMFORT_PRESSURE_PA,  # noqa: E402
                                          METRICS, PAIN_PRESSURE_PA, drive_capability_w)
from knee_bringup.fitting.study import PARETO_AXES, metric_value, status  # noqa: E402

TABLE_NAME = 'designs.csv'
PARETO_NAME = 'pareto.png'
REPORT_NAME = 'report.md'


def _fmt(v: Any) -> str:
    if v is None:
        return ''
    if isinstance(v, float):
        if not math.isfinite(v):
            return 'inf' if v > 0 else ('-inf' if v < 0 else 'nan')
        return f'{v:.6g}'
    return str(v)


def write_table(ranked: Sequence[dict[str, Any]], space: DesignSpace, path: Path,
                pareto_keys: set[str]) -> Path:
    """One row per evaluated design, best first: rank, name, phase, status, motor, free values
    (SI, field names as in the design file), every metric, whether on the Pareto front."""
    metric_names = [m for m in METRICS]
    extra = sorted({k for r in ranked for k in (r.get('metrics') or {})} - set(metric_names))
    cols = (['rank', 'name', 'status', 'feasible', 'pareto', 'motor'] + list(space.free_names)
            + metric_names + extra + ['eval_time_s', 'key'])
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for i, r in enumerate(ranked, start=1):
            m = r.get('metrics') or {}
            vals = r['design']['values']
            w.writerow([i, r['name'], status(r, space), int(bool(r.get('feasible'))),
                        int(r['key'] in pareto_keys), r['design']['motor']]
                       + [_fmt(vals.get(n)) for n in space.free_names]
                       + [_fmt(m.get(n)) for n in metric_names + extra]
                       + [_fmt(r.get('eval_time_s')), r['key']])
    return path


def plot_pareto(results: Sequence[dict[str, Any]], pareto: Sequence[int], winner_key: str | None,
                path: Path, constraints: dict[str, float] | None = None) -> Path:
    """Comfort (peak strap pressure) against tracking (knee RMSE): every feasible design, the
    Pareto front joined, the winner starred, the discomfort and pain thresholds as lines."""
    xa, ya = PARETO_AXES
    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=110)
    feas = [r for r in results if r.get('feasible')]
    ax.scatter([metric_value(r, xa) for r in feas], [metric_value(r, ya) for r in feas], s=18,
               color='0.6', label='feasible designs')
    front = sorted((results[i] for i in pareto), key=lambda r: metric_value(r, xa))
    if front:
        ax.plot([metric_value(r, xa) for r in front], [metric_value(r, ya) for r in front], 'o-',
                color='tab:blue', label='Pareto front (designs meeting every requirement)')
    win = next((r for r in results if r['key'] == winner_key), None)
    if win is not None and win.get('feasible'):
        ax.plot([metric_value(win, xa)], [metric_value(win, ya)], '*', ms=16, color='tab:red',
                label=f"winner ({win['name']})")
    for p, lab, st in ((CAPILLARY_CLOSING_PRESSURE_PA, 'capillary closing 4.3 kPa', ':'),
                       (DISCOMFORT_PRESSURE_PA, 'discomfort 13.7 kPa', '--'),
                       (PAIN_PRESSURE_PA, 'pain 52.9 kPa', '-.')):
        ax.axvline(p / 1e3, color='0.3', ls=st, lw=0.8, label=lab)
    if constraints and 'knee_rmse_deg' in constraints:
        ax.axhline(constraints['knee_rmse_deg'], color='tab:green', ls='--', lw=0.8,
                   label=f"tracking limit {constraints['knee_rmse_deg']:g} deg")
    ax.set_xlabel('peak strap pressure (kPa)  - comfort')
    ax.set_ylabel('knee tracking RMSE (deg)')
    ax.set_title('Orthosis designs: comfort against tracking')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc='best')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


_UNITS = (('_kpa', ' kPa'), ('_deg', ' deg'), ('_mm', ' mm'), ('_nm', ' N*m'), ('_n', ' N'),
          ('_w', ' W'), ('_j', ' J'), ('_kg', ' kg'), ('_mrev', ' million rev'),
          ('_mcycles', ' million strides'))


def unit_of(metric: str) -> str:
    """Unit of a metric, from its name's suffix ('' for ratios and counts)."""
    return next((u for suf, u in _UNITS if metric.endswith(suf)), '')


def _m(r: dict[str, Any], name: str, fmt: str = '.1f') -> str:
    v = metric_value(r, name)
    return format(v, fmt) if math.isfinite(v) else 'n/a'


def _offset_words(value_m: float, positive: str, negative: str) -> str:
    return f'{1e3 * abs(value_m):.1f} mm {positive if value_m >= 0 else negative}'


def explain_winner(winner: dict[str, Any], ranked: Sequence[dict[str, Any]], space: DesignSpace) -> list[str]:
    """Plain-words paragraphs on why the winner wins (comparisons with the runner-up and with
    the best-ranked named candidate)."""
    obj = space.objective
    info = METRICS[obj]
    vals = winner['design']['values']
    lines = []
    p_peak = metric_value(winner, 'strap_pressure_peak_kpa')
    lines.append(
        f"**{winner['name']}** ({winner['design']['motor']} motor) is the best design that meets every "
        f"requirement. Its {info.description} is {_m(winner, obj)}{unit_of(obj)} "
        f"({'lower' if info.lower_is_better else 'higher'} is better).")
    if math.isfinite(p_peak):
        level = ('below the capillary closing pressure' if p_peak * 1e3 < CAPILLARY_CLOSING_PRESSURE_PA
                 else 'below the discomfort threshold' if p_peak * 1e3 < DISCOMFORT_PRESSURE_PA
                 else 'above the discomfort threshold but below pain' if p_peak * 1e3 < PAIN_PRESSURE_PA
                 else 'above the pain threshold')
        lines.append(
            f"The straps press at most {p_peak:.1f} kPa on the leg, {level} "
            f"(4.3 kPa capillary closing, 13.7 kPa discomfort, 52.9 kPa pain; ANCHORS.md), and the "
            f"knee follows the recorded walking with {_m(winner, 'knee_rmse_deg')} deg RMS error.")
    lines.append(
        f"The hinge sits {_offset_words(vals['hinge_offset_anterior_m'], 'anterior', 'posterior')} and "
        f"{_offset_words(vals['hinge_offset_proximal_m'], 'proximal', 'distal')} of the condyle centre; over the "
        f"flexion the gait uses, that makes the cuffs slide (pistoning) at most "
        f"{_m(winner, 'pistoning_kinematic_peak_mm')} mm against the knee's own moving axis.")
    if math.isfinite(metric_value(winner, 'motor_torque_peak_ratio')):
        lines.append(
            f"The motor uses {100 * metric_value(winner, 'motor_torque_peak_ratio'):.0f} % of its peak "
            f"torque and {100 * metric_value(winner, 'motor_speed_peak_ratio'):.0f} % of its top speed, "
            f"{_m(winner, 'motor_energy_per_cycle_j')} J per stride; the ball screw's L10 life is "
            f"{_m(winner, 'screw_l10_mcycles')} million strides.")
    acl = metric_value(winner, 'acl_tension_change_n')
    if math.isfinite(acl):
        att = metric_value(winner, 'tibia_translation_change_mm')
        lines.append(
            f"Compared with the same subject walking without the orthosis (the healthy-mode run, "
            f"the full-strength muscles), the ACL "
            f"carries {abs(acl):.0f} N {'more' if acl > 0 else 'less'} at its peak "
            f"({_m(winner, 'acl_tension_peak_n', '.0f')} N), the PCL "
            f"{abs(metric_value(winner, 'pcl_tension_change_n')):.0f} N "
            f"{'more' if metric_value(winner, 'pcl_tension_change_n') > 0 else 'less'}, and the peak "
            f"tibial translation changes by {att:+.1f} mm (over 5 mm anterior translation would "
            f"indicate graft failure, ANCHORS.md).")
    others = [r for r in ranked if r['key'] != winner['key']]
    if others:
        ru = others[0]
        extra = '' if obj == 'strap_pressure_peak_kpa' else \
            f", peak strap pressure {_m(ru, 'strap_pressure_peak_kpa')} kPa"
        lines.append(
            f"The runner-up, {ru['name']} ({status(ru, space)}), has {info.description} "
            f"{_m(ru, obj)}{unit_of(obj)}{extra} and tracking RMSE {_m(ru, 'knee_rmse_deg')} deg.")
    cand_names = {c.name for c in space.candidates}
    cands = [r for r in ranked if r['name'] in cand_names and r['key'] != winner['key']]
    for c in cands[:3]:
        lines.append(f"Candidate {c['name']}: {status(c, space)}; {info.description} {_m(c, obj)}{unit_of(obj)}, "
                     f"pistoning {_m(c, 'pistoning_kinematic_peak_mm')} mm.")
    return lines


def drive_demand_lines(ranked: Sequence[dict[str, Any]], space: DesignSpace) -> list[str]:
    """What the gait asks of each of the study's motors (the lowest ``drive_demand_w`` of the
    simulated designs on it) against what it gives (:func:`drive_capability_w`); [] without a
    simulated design."""
    lowest: dict[str, tuple[float, str]] = {}
    for r in ranked:
        demand = (r.get('metrics') or {}).get('drive_demand_w')
        motor = (r.get('design') or {}).get('motor')
        if not isinstance(demand, (int, float)) or not math.isfinite(float(demand)) or not motor:
            continue
        if motor not in lowest or float(demand) < lowest[motor][0]:
            lowest[motor] = (float(demand), str(r.get('name', '')))
    if not lowest:
        return []
    lines = ['', 'What the gait asks of the drive (RMS motor torque x transmission x the peak screw speed '
                 'the gait asks for, against the motor\'s continuous torque x top speed: a belt ratio and '
                 'lead that keep the motor within both while it follows the set-point exist only where the '
                 'first is at most the second, for the screw forces those designs had):', '']
    for m in space.motors:
        if m.name not in lowest:
            continue
        demand, name = lowest[m.name]
        able = drive_capability_w(m.continuous_torque_nm, m.top_speed_rad_s)
        verdict = ('none of its simulated designs can follow the gait within both limits' if demand > able
                   else 'enough on this count: another limit binds (tracking, peak torque, speed)')
        lines.append(f'- {m.name}: its designs need at least {demand:.0f} W ({name}); it gives {able:.0f} W: '
                     f'{verdict}')
    return lines


def drive_tuning_lines(ranked: Sequence[dict[str, Any]], space: DesignSpace) -> list[str]:
    """How the designs' drives were tuned: the speed loop's bandwidth against each drive's own
    inertia (``speed_loop_bandwidth_rad_s``, knee_bringup.fitting.design) and the gains it gave
    per motor (what ``knee simulate`` needs to run a design again)."""
    bws: set[float] = set()
    gains: dict[str, list[float]] = {}
    for r in ranked:
        d = r.get('design', {})
        if 'speed_loop_bandwidth_rad_s' not in d.get('values', {}):
            continue
        bws.add(float(d['values']['speed_loop_bandwidth_rad_s']))
        try:
            op = Design(d.get('name', ''), d['values'], space.motor(d['motor'])).orthosis_params()
        except (DesignError, KeyError):
            continue
        gains.setdefault(d['motor'], []).append(op.speed_loop_gain_nm_s_rad)
    if not bws:
        return []
    lo, hi = min(bws), max(bws)
    span = f'{lo:.0f} rad/s' if hi - lo < 0.5 else f'{lo:.0f}-{hi:.0f} rad/s'
    per_motor = '; '.join(f'{m} {min(g):.3g}' + ('' if max(g) - min(g) < 1e-3 * max(g) else f'-{max(g):.3g}')
                          for m, g in sorted(gains.items()))
    return [f"- Each design's drive has its speed loop tuned for its motor and belt: {span} against "
            "the drive's own inertia (rotor + screw through the belt; speed_loop_bandwidth_rad_s)"
            + (f', speed_loop_gain_nm_s_rad {per_motor} N*m*s/rad.' if per_motor else '.')]


def write_report(path: Path, *, space: DesignSpace, subject_name: str, inputs: Sequence[str],
                 ranked: Sequence[dict[str, Any]], pareto_names: Sequence[str], executor: str,
                 evaluated: int, reused: int, knee_model: str, controller: str,
                 optimiser_message: str, loads: str = '', input_notes: Sequence[str] = ()) -> Path:
    """The markdown report (see docs/fitting.md).  ``loads``: what the simulations carry
    (:func:`knee_bringup.fitting.evaluate.loads_description`); ``input_notes``: what the inputs
    lack (cycles left out, signals missing)."""
    winner = next((r for r in ranked if status(r, space) == 'ok'), None)
    out = [f'# Orthosis fitting study: {space.study}', '',
           f'- subject: {subject_name}', f"- gait recordings: {', '.join(inputs)}",
           f'- design file: {space.source} (content {space.digest()})',
           f"- objective: minimise {space.objective}" if METRICS[space.objective].lower_is_better
           else f"- objective: maximise {space.objective}",
           f"- constraints: {'; '.join(c.describe() for c in space.constraints) or 'none'}",
           f"- free parameters: {', '.join(f'{n} in [{lo:g}, {hi:g}]' for n, (lo, hi) in space.free.items())}",
           f"- motors: {', '.join(m.name for m in space.motors)}",
           f'- designs ranked: {len(ranked)} ({evaluated} evaluated now, {reused} taken from the result store); '
           f'executor: {executor}',
           f'- knee model: {knee_model}; controller: {controller}',
           *([f'- loads: {loads}'] if loads else []),
           *(f'- input note: {n}' for n in input_notes),
           f'- optimiser: {space.optimiser}: {optimiser_message}', '']
    out.append('## Why the winner wins')
    out.append('')
    if winner is None:
        out.append('No design meets every requirement. The closest ones and the reasons are in the '
                   'table below; widen the free ranges, choose another motor or relax a constraint.')
        out.extend(drive_demand_lines(ranked, space))
    else:
        out.extend(explain_winner(winner, ranked, space))
    shown = [('strap_pressure_peak_kpa', 'peak pressure kPa', '.1f'), ('knee_rmse_deg', 'RMSE deg', '.2f'),
             ('pistoning_kinematic_peak_mm', 'pistoning mm', '.1f')]
    if space.objective not in [c for c, _, _ in shown]:
        shown.insert(0, (space.objective, space.objective, '.4g'))
    out += ['', '## Ranking (top 10)', '',
            '| rank | design | motor | status | ' + ' | '.join(h for _, h, _ in shown) + ' |',
            '|---|---|---|---|' + '---|' * len(shown)]
    for i, r in enumerate(ranked[:10], start=1):
        out.append(f"| {i} | {r['name']} | {r['design']['motor']} | {status(r, space)} | "
                   + ' | '.join(_m(r, c, f) for c, _, f in shown) + ' |')
    infeasible = [r for r in ranked if not r.get('feasible')]
    out += ['', f'## Infeasible designs ({len(infeasible)})', '']
    reasons: dict[str, int] = {}
    for r in infeasible:
        reason = str(r.get('reason'))
        head = reason.split(':')[0]
        reasons[head] = reasons.get(head, 0) + 1
    out += [f'- {k}: {v}' for k, v in sorted(reasons.items())] or ['- none']
    for r in infeasible[:5]:
        out.append(f"  - {r['name']}: {r.get('reason')}")
    out += ['', '## Pareto front (comfort against tracking)', '',
            f"Non-dominated designs on peak strap pressure and knee RMSE, among those that meet every "
            f"requirement: "
            f"{', '.join(pareto_names) or 'none'}. Figure: [{PARETO_NAME}]({PARETO_NAME}); "
            f"every design and metric: [{TABLE_NAME}]({TABLE_NAME}).", '']
    out += ['## Limits of this study', '',
            '- The healthy-mode comparison (ACL/PCL tension, anterior tibial translation) is against a '
            'quadriceps-driven run of the same knee model with a feedforward set-point; where the '
            'knee model used has no ligaments, those columns are empty.',
            f'- Tracking is that of: {controller}'
            + ('.' if controller.startswith('project MPC') else '; the project MPC tracks better '
               '(knee fit --controller mpc).'),
            *drive_tuning_lines(ranked, space), '']
    path.write_text('\n'.join(out), encoding='utf-8')
    return path
