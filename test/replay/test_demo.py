# SPDX-License-Identifier: Apache-2.0
"""``make demo`` end to end: ``dynamic-predictor demo`` on the bundled bag (its first 300
samples), its printed tables checked against an independent computation from the bags.

The recorded bag and the predictions bag the demo wrote are read back; the one-step and
horizon errors are recomputed from them (predicted minus recorded joint position at the
recorded sample times; the UR5's joints are revolute, ``pin.difference`` is a subtraction)
and binned by lead with the lead-bin edges of the configuration. The printed error table and
``summary.json`` must say the same; the calibration table must show the HOP predictor's
error estimates (every comparison judged or counted below the floor, none without an
estimate) with the numbers of ``summary.json``.
"""

import json
from pathlib import Path
import subprocess
import sys

import numpy as np

from dynamic_predictor.replay import BagSource, load_config
from dynamic_predictor.replay.outputs import PREDICTED_JOINT_STATES, PREDICTED_TRAJECTORY
from dynamic_predictor.replay.stats import lead_bin_edges

ROOT = Path(__file__).resolve().parents[2]
EXE = Path(sys.executable).parent / 'dynamic-predictor'
BAG = ROOT / 'bags' / 'ur5_stiff_pd'
CONFIG = ROOT / 'config' / 'replay_ur5_stiff_pd.yaml'
SAMPLES = 300


def _stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _read(path, topics):
    src = BagSource(path)
    return [(topic, msg) for topic, _, _, msg in src.messages(dict.fromkeys(topics, 'x'))]


def test_make_demo_prints_what_the_bags_say(tmp_path):
    out = tmp_path / 'demo_out'
    cmd = ([str(EXE)] if EXE.exists() else [sys.executable, '-m', 'dynamic_predictor.cli'])
    r = subprocess.run(cmd + ['demo', '--out', str(out), '--max-samples', str(SAMPLES)],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    text = r.stdout
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['method']['name'] == 'hop' and 'Predictor' in summary['predictor']
    assert summary['counts']['samples'] == SAMPLES
    joints = summary['coordinates']

    # the recording, by stamp (the first SAMPLES joint states)
    recorded = {}
    for _, msg in _read(BAG, ['/joint_states']):
        if len(recorded) < SAMPLES:
            recorded[_stamp(msg)] = dict(zip(msg.name, msg.position))
    rec = {t: np.array([d[j] for j in joints]) for t, d in recorded.items()}

    one, lead, dq = [], [], []
    for topic, msg in _read(out / 'predictions', [PREDICTED_JOINT_STATES,
                                                  PREDICTED_TRAJECTORY]):
        if topic == PREDICTED_JOINT_STATES:
            q = dict(zip(msg.name, msg.position))
            one.append(np.array([q[j] for j in joints]) - rec[_stamp(msg)])
            continue
        t0 = _stamp(msg)
        order = [list(msg.joint_names).index(j) for j in joints]
        for p in msg.points:
            t = t0 + p.time_from_start.sec * 1_000_000_000 + p.time_from_start.nanosec
            lead.append((t - t0) * 1e-9)
            dq.append(np.asarray(p.positions)[order] - rec[t])
    one, lead, dq = np.array(one), np.array(lead), np.array(dq)

    # one step: every sample but the last predicted; the same max errors as the summary
    assert len(one) == summary['counts']['predictions_one_step'] == SAMPLES - 1
    np.testing.assert_allclose(np.abs(one).max(axis=0),
                               summary['one_step']['position']['max_abs'], rtol=1e-12)
    # horizon: per lead bin the same comparisons, RMS and max per joint as the summary ...
    cfg = load_config(CONFIG)
    edges = lead_bin_edges(cfg.checkpoints, cfg.horizon)
    bins = np.searchsorted(edges[1:-1], lead, side='left')
    lines = text.splitlines()
    head = lines.index(next(x for x in lines if x.strip().startswith('joint') and 'lead' in x))
    for b, h in enumerate(summary['horizon']):
        sel = dq[bins == b]
        assert len(sel) == h['count'] > 0
        rmse = np.sqrt(np.mean(sel ** 2, axis=0))
        mx = np.abs(sel).max(axis=0)
        np.testing.assert_allclose(rmse, h['position']['rmse'], rtol=1e-9)
        np.testing.assert_allclose(mx, h['position']['max_abs'], rtol=1e-12)
        # ... and as the printed table (each cell rmse/max to 2 significant digits)
        for i, name in enumerate(joints):
            row = lines[head + 2 + i].split()
            assert row[0] == name
            cell_rmse, cell_max = (float(x) for x in row[1 + b].split('/'))
            assert cell_rmse == float(f'{rmse[i]:.1e}') and cell_max == float(f'{mx[i]:.1e}')

    # calibration: the HOP predictor's estimates, every comparison accounted for
    assert 'error estimates: none' not in text
    rows = {}
    cal_head = lines.index(next(x for x in lines if 'judged' in x and 'below floor' in x))
    for line in lines[cal_head + 1:]:
        if not line.startswith('  '):
            break
        label = 'one step' if line.strip().startswith('one step') else line.split('ms')[0]
        rows[label.strip()] = line.split()[-7:]  # median p95 max underestimated % judged below
    entries = [('one step', summary['one_step'], SAMPLES - 1)] + [
        (f'lead {h["checkpoint"] * 1e3:g}', h, h['count']) for h in summary['horizon']]
    for label, h, n in entries:
        c = h['calibration']['position']
        assert c['no_estimate'] == 0 and c['count'] + c['below_floor'] == n
        med, p95, mx, under, percent, judged, below = rows[label]
        assert percent == '%'
        assert (float(med), float(p95), float(mx)) == tuple(
            float(f'{c[k]:.2g}') for k in ('ratio_median', 'ratio_p95', 'ratio_max'))
        assert float(under) == round(100 * c['fraction_underestimated'], 1)
        assert int(judged) == c['count'] and int(below) == c['below_floor']
    assert (out / 'plots').is_dir() and any((out / 'plots').glob('*.png'))
