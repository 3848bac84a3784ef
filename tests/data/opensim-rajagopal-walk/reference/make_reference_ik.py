"""Reference knee angle of the Rajagopal walk from OpenSim 4.6: Scale, then inverse kinematics.

Run it with OpenSim's own Python, in its own virtual environment (OpenSim's wheel bundles a
casadi of its own, so it never shares a process with the project's)::

    python3 -m venv /tmp/osim-venv && /tmp/osim-venv/bin/pip install opensim==4.6
    /tmp/osim-venv/bin/python tests/data/opensim-rajagopal-walk/reference/make_reference_ik.py

It uses the setup files of this folder unchanged except for their paths:

1. ``Scale/scale_setup_walk_scaleOnly.xml``: the generic ``Models/Rajagopal2016.osim`` with
   ``Scale/markerset_walk_preScale.xml``, scaled by the marker distances of
   ``ExpData/static_walk_1.trc`` (0-0.3 s), then the markers placed on that static pose.
2. ``IK/ik_setup_walk.xml``: that scaled model, ``ExpData/motion_capture_walk.trc``, 0-2.37 s,
   the setup's marker weights.

and writes ``reference/ik_knee_angle.csv`` beside this script: ``time_s``, ``knee_angle_r_deg``,
``knee_angle_l_deg`` (the model's knee coordinates as OpenSim reports them: negative in
flexion), plus the IK's marker error (``marker_rms_error_mm``, ``marker_max_error_mm``).
Everything else OpenSim writes stays in a temporary folder.
"""
from __future__ import annotations

import csv
import math
import shutil
import sys
import tempfile
from pathlib import Path

import opensim as osim

HERE = Path(__file__).resolve().parent
DATA = HERE.parent
OUT = HERE / 'ik_knee_angle.csv'


def main() -> int:
    with tempfile.TemporaryDirectory(prefix='rajagopal-ik-') as tmp:
        work = Path(tmp)
        for sub in ('ExpData', 'Scale', 'IK', 'Models'):
            shutil.copytree(DATA / sub, work / sub)
        # the scale setup names the generic model '../generic_unscaled.osim' (a copy of
        # Rajagopal2016.osim in the opensim-models pipeline, README_Rajagopal.txt)
        shutil.copy(work / 'Models' / 'Rajagopal2016.osim', work / 'generic_unscaled.osim')
        for p in work.rglob('*'):
            p.chmod(0o755 if p.is_dir() else 0o644)

        scale = osim.ScaleTool(str(work / 'Scale' / 'scale_setup_walk_scaleOnly.xml'))
        # paths in the setup are relative to the setup file's folder
        scale.setPathToSubject(str(work / 'Scale') + '/')
        if not scale.run():
            print('ScaleTool failed', file=sys.stderr)
            return 1
        scaled = work / 'Scale' / 'subject_scaled_walk.osim'
        if not scaled.is_file():
            print(f'ScaleTool wrote no {scaled}', file=sys.stderr)
            return 1

        ik = osim.InverseKinematicsTool(str(work / 'IK' / 'ik_setup_walk.xml'))
        model = osim.Model(str(scaled))
        model.initSystem()
        ik.setModel(model)
        ik.set_marker_file(str(work / 'ExpData' / 'motion_capture_walk.trc'))
        out_mot = work / 'IK' / 'ik_output_walk.mot'
        ik.set_output_motion_file(str(out_mot))
        ik.set_results_directory(str(work / 'IK'))
        if not ik.run():
            print('InverseKinematicsTool failed', file=sys.stderr)
            return 1

        table = osim.TimeSeriesTable(str(out_mot))
        labels = list(table.getColumnLabels())
        times = list(table.getIndependentColumn())
        deg = table.getTableMetaDataAsString('inDegrees').strip().lower() == 'yes'
        cols = {}
        for name in ('knee_angle_r', 'knee_angle_l'):
            col = table.getDependentColumnAtIndex(labels.index(name))
            vals = [col[i] for i in range(col.size())]
            cols[name] = vals if deg else [math.degrees(v) for v in vals]
        errors = _marker_errors(work / 'IK')
        with open(OUT, 'w', newline='', encoding='utf-8') as fh:
            w = csv.writer(fh)
            w.writerow(['time_s', 'knee_angle_r_deg', 'knee_angle_l_deg', 'marker_rms_error_mm',
                        'marker_max_error_mm'])
            for i, t in enumerate(times):
                rms, mx = errors.get(round(t, 6), (math.nan, math.nan))
                w.writerow([f'{t:.4f}', f'{cols["knee_angle_r"][i]:.4f}',
                            f'{cols["knee_angle_l"][i]:.4f}', f'{rms:.3f}', f'{mx:.3f}'])
        print(f'wrote {OUT} ({len(times)} frames, OpenSim {osim.GetVersion()})')
    return 0


def _marker_errors(folder: Path) -> dict[float, tuple[float, float]]:
    """IK marker errors per time (m in the .sto -> mm), when OpenSim wrote them."""
    files = sorted(folder.glob('*_ik_marker_errors.sto'))
    if not files:
        return {}
    table = osim.TimeSeriesTable(str(files[0]))
    labels = list(table.getColumnLabels())
    t = list(table.getIndependentColumn())
    rms = table.getDependentColumnAtIndex(labels.index('marker_error_RMS'))
    mx = table.getDependentColumnAtIndex(labels.index('marker_error_max'))
    return {round(t[i], 6): (1000 * rms[i], 1000 * mx[i]) for i in range(len(t))}


if __name__ == '__main__':
    sys.exit(main())
