# SPDX-License-Identifier: Apache-2.0
"""Fleet outputs: ``fleet.json``, ``fleet.md``, the figures and the comparison of two runs.

Everything here reads the JSON body of a run (:meth:`FleetResult.to_dict`, i.e.
``fleet.json``), so a report can be made again, or two runs compared, from their files
alone; the figures also use the merged statistics (rebuilt from ``statistics_state``).

Per-lead numbers of a robot are the maxima over its coordinates (joints, and the base's six
for a floating base) of the per-coordinate statistics of the merged replays: RMS, p95 and max
of |error| at recorded sample times, one line for the one-step predictions and one per lead
bin of the horizon predictions. The calibration columns are the replay's: the ratio actual /
estimated of the max-norm error over all comparisons (median, p95, max) and the fraction of
comparisons whose error exceeded its estimate.
"""

import json
import math
from pathlib import Path
import textwrap

__all__ = ['bag_score', 'compare', 'compare_markdown', 'leads', 'load', 'make_plots',
           'markdown', 'write_comparison', 'write_report', 'SAME_WITHIN', 'WORST_BAGS']

#: relative change of an error within which two runs are called the same: above the 2.3 %
#: resolution of the histogram quantiles, below changes a user acts on
SAME_WITHIN = 0.05
#: bags listed (and plotted) as the worst of each robot
WORST_BAGS = 5
_REASON_CHARS = 300


def _f(x, fmt='.2e'):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return '-'
    return format(x, fmt)


def _max(values):
    vals = [v for v in (values or []) if v is not None and math.isfinite(v)]
    return max(vals) if vals else None


def load(path):
    """Return the body of a run's ``fleet.json`` (a path to the file or its directory)."""
    p = Path(path)
    if p.is_dir():
        p = p / 'fleet.json'
    with open(p) as fh:
        body = json.load(fh)
    if body.get('format') != 'dynamic_predictor.fleet/1':
        raise ValueError(f'{p}: not a fleet report (format {body.get("format")!r})')
    return body


def leads(group):
    """Rows of a group, one per lead: ``(label, lead, entry)`` for the one step and each bin.

    ``entry``: ``count``, ``position`` / ``velocity`` with ``rmse``, ``p95``, ``max`` (maxima
    over the coordinates), ``calibration`` (the replay's, position and velocity).
    """
    out = []
    one = group.get('one_step') or {}
    if one:
        lead = one.get('mean_lead')
        out.append(('one step', lead, _entry(one, one.get('position', {}).get('count', 0))))
    for h in group.get('horizon') or []:
        lo, hi = (x * 1e3 for x in h['lead_range'])
        out.append((f'{h["checkpoint"] * 1e3:g} ms ({lo:.3g}, {hi:.3g}]', h['checkpoint'],
                    _entry(h, h.get('count', 0))))
    return out


def _entry(e, count):
    res = {'count': count}
    for what in ('position', 'velocity'):
        s = e.get(what) or {}
        res[what] = {'rmse': _max(s.get('rmse')), 'p95': _max(s.get('p95_abs')),
                     'max': _max(s.get('max_abs'))}
    res['calibration'] = e.get('calibration') or {}
    return res


def bag_score(row):
    """Return ``(error, label)``, by which bags are ranked.

    The RMS position error (max over coordinates) in the longest lead bin with comparisons,
    else of the one step; ``(None, '')`` without comparisons.
    """
    for h in reversed(row.get('horizon') or []):
        if h.get('count') and h['position']['rmse'] is not None:
            return h['position']['rmse'], f'lead {h["checkpoint"] * 1e3:g} ms'
    one = row.get('one_step') or {}
    if one.get('count') and one['position']['rmse'] is not None:
        return one['position']['rmse'], 'one step'
    return None, ''


def _worst(body, group_key, n=WORST_BAGS):
    names = set(body['groups'][group_key]['bag_names'])
    scored = []
    for r in body['bags']:
        if r['name'] in names:
            score, label = bag_score(r)
            if score is not None:
                scored.append((score, label, r))
    scored.sort(key=lambda x: -x[0])
    return scored[:n]


def _ratio(cal, key):
    """Return a calibration ratio as text (a quantile in the overflow bin: '> max')."""
    value = cal.get(key)
    if value is None and cal.get('count'):
        from dynamic_predictor.replay.stats import RATIO_MAX

        return f'> {RATIO_MAX:.0e}'
    return _f(value, '.3g')


def _mb(x):
    return '-' if x is None else f'{x / 2**20:.0f} MiB' if isinstance(x, (int, float)) else str(x)


def markdown(body):
    """Return the text of ``fleet.md`` for a run's body."""
    tot = body['totals']
    cfg = body['config']
    cl = body.get('cluster') or {}
    lines = [f'# Fleet replay: {body["out"]}', '']
    method = ', '.join(f'{k} {v}' for k, v in cfg['method'].items())
    lines.append(f'Configuration {body["config_digest"]}: {method}; torque source '
                 f'{cfg["torque_source"]}; one step at every {cfg["every"]} sample(s), a '
                 f'{cfg["horizon"] * 1e3:g} ms horizon at every {cfg["horizon_every"]}th; '
                 'lead bins centred on '
                 + ', '.join(f'{c * 1e3:g}' for c in cfg['checkpoints']) + ' ms.')
    statuses = ', '.join(f'{k} {v}' for k, v in sorted(tot['statuses'].items()))
    lines.append('')
    lines.append(f'{tot["bags"]} bags ({statuses}): {tot["replayed"]} replayed by this run, '
                 f'{tot["resumed"]} done by an earlier one (same configuration, bag '
                 f'unchanged); {tot["samples"]} joint-state samples, '
                 f'{tot["bag_seconds"]:.1f} s of bag time.')
    if cl.get('kind', '').startswith('none'):
        lines.append('No task ran (every bag was done).')
    else:
        lines.append(
            f'Cluster: {cl.get("kind")} ({cl.get("address")}), {cl.get("workers")} workers, '
            f'{cl.get("threads")} threads, memory limit {_mb(cl.get("memory_limit_per_worker"))}'
            f' per worker, allowed-failures {cl.get("allowed_failures")}; start-up '
            f'{_f(cl.get("startup_seconds"), ".2f")} s. Tasks: {_f(tot["task_time"], ".1f")} s'
            f', {_f(tot["bags_per_second"], ".2f")} bags/s, '
            f'{_f(tot["samples_per_second"], ".0f")} samples/s, '
            f'{_f(tot.get("task_cpu_time"), ".1f")} CPU s in the workers ('
            f'{_f(tot["task_cpu_time"] / tot["task_time"] if tot["task_time"] else None, ".2f")}'
            f' cores on average); peak resident memory of a worker process '
            f'{_f(tot.get("rss_max_mb"), ".0f")} MB.')
    retried = [r for r in body['bags'] if not r['resumed'] and r['lost_attempts']]
    if retried:
        lines.append(f'**{len(retried)} bag(s) retried by Dask after their worker died**: '
                     + ', '.join(f'{r["name"]} ({r["attempts"]} attempts)' for r in retried)
                     + '.')
    else:
        lines.append('No worker died while running a task (no task was retried).')
    lines += ['', 'Errors are predicted minus recorded at the recorded sample times (position: '
              'pin.difference, rad or m; velocity: rad/s or m/s), per robot the maximum over its '
              'coordinates of the per-coordinate RMS / p95 / max over every comparison in the '
              'lead bin, the statistics of all its bags merged exactly. Calibration: actual / '
              'estimated max-norm error of each comparison whose actual error is above the '
              'calibration floor (median, p95, max; <= 1: the estimate bounds the error) and '
              'the fraction underestimated.', '']
    for key, g in body['groups'].items():
        lines.append(f'## {key}')
        lines.append('')
        lines.append(f'{g["bags"]} bags ('
                     + ', '.join(f'{k} {v}' for k, v in sorted(g['statuses'].items()))
                     + f'), {g["samples"]} samples, {g["bag_seconds"]:.1f} s, '
                     f'{len(g["coordinates"])} coordinates; predictions: one step '
                     f'{g["counts"].get("predictions_one_step", 0)} (failed '
                     f'{g["counts"].get("failed_one_step", 0)}), horizon '
                     f'{g["counts"].get("predictions_horizon", 0)} (failed '
                     f'{g["counts"].get("failed_horizon", 0)}).')
        lines.append('')
        lines.append('| lead | comparisons | RMS position | p95 position | max position | '
                     'RMS velocity | max velocity | ratio median | ratio p95 | ratio max | '
                     'underestimated |')
        lines.append('|---|---|---|---|---|---|---|---|---|---|---|')
        for label, _, e in leads(g):
            c = (e['calibration'].get('position') or {})
            under = c.get('fraction_underestimated')
            ratio = {k: _ratio(c, k) for k in ('ratio_median', 'ratio_p95', 'ratio_max')}
            lines.append(
                f'| {label} | {e["count"]} | {_f(e["position"]["rmse"])} | '
                f'{_f(e["position"]["p95"])} | {_f(e["position"]["max"])} | '
                f'{_f(e["velocity"]["rmse"])} | {_f(e["velocity"]["max"])} | '
                f'{ratio["ratio_median"]} | {ratio["ratio_p95"]} | {ratio["ratio_max"]} | '
                f'{"-" if under is None else f"{100 * under:.1f} %"} |')
        worst = _worst(body, key)
        if worst:
            lines += ['', f'Worst bags of {key} (RMS position error, max over coordinates, in '
                      'the longest lead bin with comparisons):', '',
                      '| bag | status | at | RMS position | samples |', '|---|---|---|---|---|']
            for score, label, r in worst:
                lines.append(f'| {r["name"]} | {r["status"]} | {label} | {_f(score)} | '
                             f'{r["samples"]} |')
        lines.append('')
    problems = [r for r in body['bags'] if r['status'] != 'ok']
    if problems or body.get('missing_inputs'):
        lines += ['## Bags with problems', '',
                  'Damaged bags (status damaged) are in the aggregate with what could be read; '
                  'the others are not.', '', '| bag | status | reason |', '|---|---|---|']
        for r in problems:
            reason = textwrap.shorten(str(r.get('reason') or ''), _REASON_CHARS) or '-'
            lines.append(f'| {r["name"]} | {r["status"]} | {reason.replace("|", "/")} |')
        for m in body.get('missing_inputs') or []:
            lines.append(f'| - | missing input | {m} |')
        lines.append('')
    for w in body.get('warnings') or []:
        lines.append(f'Warning: {w}')
    lines.append('Per-bag rows: fleet.json (bags); per-bag summaries: bags/<name>/summary.json.')
    return '\n'.join(lines) + '\n'


def write_report(result, out=None):
    """Write ``fleet.json`` and ``fleet.md`` of ``result`` into ``out``.

    ``out`` defaults to the run's own directory. Returns ``(json path, md path, body)``.
    """
    out = Path(out or result.out)
    body = result.to_dict()
    jpath = out / 'fleet.json'
    tmp = out / 'fleet.json.tmp'
    with open(tmp, 'w') as fh:
        json.dump(body, fh, indent=1, allow_nan=False)
        fh.write('\n')
    tmp.replace(jpath)
    mpath = out / 'fleet.md'
    mpath.write_text(markdown(body))
    return jpath, mpath, body


# ------------------------------------------------------------------ figures
def make_plots(result, out_dir):
    """Write the fleet's PNG figures into ``out_dir``; return their paths.

    ``error_vs_lead.png``: per robot the RMS position and velocity error (max over
    coordinates; dashed: p95) against the lead. ``worst_bags.png``: the worst bags of each
    robot (:func:`bag_score`) against the robot's median bag. ``calibration_ratio.png``: per
    robot the cumulative distribution of actual / estimated error (position) per lead bin,
    from the merged calibration histograms (at 1: the fraction the estimate bounded).
    ``calibration_<robot>.png``: the replay's calibration figure of the robot's merged
    statistics (estimated vs actual error), when the predictions carried estimates.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    from dynamic_predictor.replay.outputs import calibration_figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    body = result.to_dict(state=False)
    paths = []
    groups = body['groups']
    # error vs lead
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for key, g in groups.items():
        pts = [(lead, e) for _, lead, e in leads(g) if e['count'] and lead]
        if not pts:
            continue
        pts.sort(key=lambda x: x[0])
        L = np.array([p[0] for p in pts])
        for ax, what in ((axes[0], 'position'), (axes[1], 'velocity')):
            rmse = np.array([p[1][what]['rmse'] or np.nan for p in pts], dtype=float)
            p95 = np.array([p[1][what]['p95'] or np.nan for p in pts], dtype=float)
            line, = ax.loglog(L, np.maximum(rmse, 1e-17), marker='o', ms=3,
                              label=f'{key} ({g["bags"]} bags)')
            ax.loglog(L, np.maximum(p95, 1e-17), ls='--', color=line.get_color(), lw=0.8)
    for ax, what in ((axes[0], 'position'), (axes[1], 'velocity')):
        ax.set_xlabel('lead time [s]')
        ax.set_ylabel(f'RMS {what} error (max over coordinates)')
        ax.grid(True, which='both', alpha=0.3)
    if groups:
        axes[0].legend(fontsize=7)
    fig.suptitle('fleet: error vs lead per robot (solid RMS, dashed p95)', fontsize=9)
    fig.tight_layout()
    p = out_dir / 'error_vs_lead.png'
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    # worst bags
    n = max(1, len(groups))
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.2 + 0.45 * WORST_BAGS * n), squeeze=False)
    for ax, (key, g) in zip(axes[:, 0], groups.items() or [('none', None)]):
        if g is None:
            ax.text(0.5, 0.5, 'no bag with statistics', ha='center', transform=ax.transAxes)
            continue
        worst = _worst(body, key)
        all_scores = [s for s, _, _ in _worst(body, key, n=len(body['bags']))]
        if not worst:
            ax.text(0.5, 0.5, 'no comparisons', ha='center', transform=ax.transAxes)
            continue
        names = [r['name'] for _, _, r in worst][::-1]
        vals = [s for s, _, _ in worst][::-1]
        ax.barh(names, vals, color='tab:red', alpha=0.7)
        med = float(np.median(all_scores))
        ax.axvline(med, color='k', ls='--', lw=1, label=f'median bag {med:.2e}')
        ax.set_xscale('log')
        ax.set_xlabel(f'RMS position error ({worst[0][1]}), max over coordinates')
        ax.set_title(f'{key}: worst {len(worst)} of {len(all_scores)} bags', fontsize=8)
        ax.tick_params(axis='y', labelsize=7)
        ax.legend(fontsize=7)
    fig.tight_layout()
    p = out_dir / 'worst_bags.png'
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    # calibration: actual / estimated
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4), squeeze=False)
    cmap = plt.get_cmap('viridis')
    for ax, (key, g) in zip(axes[0], result.groups.items() or [('none', None)]):
        ax.set_title(key, fontsize=8)
        if g is None:
            continue
        st = g['statistics']
        series = [('one step', st.one_cal_q, 0, 'black')] + [
            (f'lead {c * 1e3:g} ms', st.cal_q, i, cmap(i / max(1, st.nbins - 1)))
            for i, c in enumerate(st.checkpoints)]
        lo, hi, drawn = math.inf, -math.inf, False
        for label, cal, row, color in series:
            counts = cal.ratio.counts[row]
            total = int(counts.sum())
            if not total:
                continue
            # the cumulative distribution at the upper edge of every histogram bin (the
            # underflow bin's is the lowest edge, the overflow's drawn at the highest): at 1
            # it is the fraction of comparisons whose error the estimate bounded
            edges = cal.ratio.bins.edges()
            upper = np.concatenate([edges[:1], edges[1:], edges[-1:]])
            cdf = np.cumsum(counts) / total
            ax.step(upper, cdf, where='post', color=color, label=f'{label} ({total})')
            used = np.flatnonzero(counts)
            lo = min(lo, upper[max(used[0] - 1, 0)])
            hi = max(hi, upper[used[-1]])
            drawn = True
        if drawn:
            ax.axvline(1.0, color='r', ls='--', lw=1, label='actual = estimated')
            ax.set_xscale('log')
            ax.set_xlim(min(lo, 1.0) / 10, max(hi, 1.0) * 10)
            ax.set_ylim(0, 1.02)
            ax.legend(fontsize=6)
        else:
            ax.text(0.5, 0.5, 'no error estimates', ha='center', transform=ax.transAxes)
        ax.set_xlabel('actual / estimated position error (max-norm)')
        ax.set_ylabel('fraction of comparisons with a smaller ratio')
    fig.suptitle('fleet: calibration of the error estimate', fontsize=9)
    fig.tight_layout()
    p = out_dir / 'calibration_ratio.png'
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    for key, g in result.groups.items():
        st = g['statistics']
        if st.one_cal_q.with_estimate() or st.cal_q.with_estimate():
            safe = ''.join(ch if ch.isalnum() or ch in '._-' else '_' for ch in key)
            p = out_dir / f'calibration_{safe}.png'
            calibration_figure(st, p, title=f'{key}, {g["bags"]} bags')
            paths.append(p)
    return paths


# ------------------------------------------------------------------ comparison
def _flat(d, prefix=''):
    out = {}
    for k, v in (d or {}).items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flat(v, key + '.'))
        else:
            out[key] = v
    return out


def _verdict(new, old):
    if new is None or old is None:
        return 'n/a', None
    if old == 0:
        return ('same' if new == 0 else 'worse'), None
    ratio = new / old
    if ratio < 1 - SAME_WITHIN:
        return 'better', ratio
    if ratio > 1 + SAME_WITHIN:
        return 'worse', ratio
    return 'same', ratio


def _lead_key(label):
    return label.split(' (')[0]


def _bag_leads(row):
    """Return a bag row's RMS position errors (max over coordinates) per lead with comparisons.

    Keys: ``'one step'`` and the bins' centres (``'20 ms'``).
    """
    out = {}
    one = row.get('one_step') or {}
    if one.get('count') and one['position']['rmse'] is not None:
        out['one step'] = one['position']['rmse']
    for h in row.get('horizon') or []:
        if h.get('count') and h['position']['rmse'] is not None:
            out[f'{h["checkpoint"] * 1e3:g} ms'] = h['position']['rmse']
    return out


def _common_lead(a, b):
    """Return the longest lead both runs of a bag compared at (``'one step'``: shortest)."""
    common = set(a) & set(b)
    if not common:
        return None
    return max(common, key=lambda k: -1.0 if k == 'one step' else float(k.split()[0]))


def compare(new, old):
    """Compare two runs' bodies (``fleet.json``): per robot and lead, and per bag.

    Returns a JSON-ready dict: ``config_changes`` (keys whose values differ: old, new),
    ``version_changes``, ``groups`` (per robot present in both: per lead -- the one step
    and the lead bins, matched on their centres -- the comparisons, RMS position / velocity
    error (max over coordinates), p95, calibration, and the verdict on the RMS position
    error: ``better`` / ``worse`` beyond ``SAME_WITHIN`` relative, else ``same``; ``n/a``
    for a lead only one run has), ``only_new`` / ``only_old`` robots, ``bags`` (bags in
    both: the verdict of each on its RMS position error at the longest lead both runs
    compared it at, the tally, the largest changes).
    """
    fa, fb = _flat(new.get('config')), _flat(old.get('config'))
    config_changes = {k: {'old': fb.get(k), 'new': fa.get(k)}
                      for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)}
    va, vb = new.get('versions') or {}, old.get('versions') or {}
    version_changes = {k: {'old': vb.get(k), 'new': va.get(k)}
                       for k in sorted(set(va) | set(vb)) if va.get(k) != vb.get(k)}

    def pick(e, what, stat):
        return None if e is None else e[what][stat]

    def cal(e, stat):
        return None if e is None else (e['calibration'].get('position') or {}).get(stat)

    groups = {}
    for robot in sorted(set(new['groups']) & set(old['groups'])):
        ga, gb = new['groups'][robot], old['groups'][robot]
        # leads are matched on the one step and the bins' centres (the ranges of the bins
        # depend on their neighbours: both are given when they differ)
        la = {_lead_key(label): (label, e) for label, _, e in leads(ga)}
        lb = {_lead_key(label): (label, e) for label, _, e in leads(gb)}
        rows = []
        for lk in [x for x in la if x in lb] + [x for x in la if x not in lb] + [
                x for x in lb if x not in la]:
            label_a, ea = la.get(lk, (None, None))
            label_b, eb = lb.get(lk, (None, None))
            label = label_a or label_b
            if label_a and label_b and label_a != label_b:
                label = f'{label_a}, old {label_b[len(lk) + 1:]}'
            verdict, ratio = _verdict(pick(ea, 'position', 'rmse'),
                                      pick(eb, 'position', 'rmse'))
            rows.append({
                'lead': label,
                'count': {'old': eb and eb['count'], 'new': ea and ea['count']},
                'position_rmse': {'old': pick(eb, 'position', 'rmse'),
                                  'new': pick(ea, 'position', 'rmse')},
                'position_p95': {'old': pick(eb, 'position', 'p95'),
                                 'new': pick(ea, 'position', 'p95')},
                'velocity_rmse': {'old': pick(eb, 'velocity', 'rmse'),
                                  'new': pick(ea, 'velocity', 'rmse')},
                'calibration': {'old': None if eb is None else (
                    eb['calibration'].get('position') or {}),
                    'new': None if ea is None else (ea['calibration'].get('position') or {})},
                'fraction_underestimated': {'old': cal(eb, 'fraction_underestimated'),
                                            'new': cal(ea, 'fraction_underestimated')},
                'ratio': ratio, 'verdict': verdict})
        groups[robot] = {'bags': {'old': gb['bags'], 'new': ga['bags']}, 'leads': rows}
    rows_a = {r['name']: r for r in new['bags']}
    rows_b = {r['name']: r for r in old['bags']}
    per_bag, tally = [], {'better': 0, 'worse': 0, 'same': 0, 'n/a': 0}
    for name in sorted(set(rows_a) & set(rows_b)):
        a, b = _bag_leads(rows_a[name]), _bag_leads(rows_b[name])
        at = _common_lead(a, b)
        verdict, ratio = _verdict(a[at], b[at]) if at else ('n/a', None)
        tally[verdict] += 1
        per_bag.append({'name': name, 'robot': rows_a[name]['robot'], 'at': at,
                        'old': b.get(at), 'new': a.get(at), 'ratio': ratio,
                        'verdict': verdict, 'status': {'old': rows_b[name]['status'],
                                                       'new': rows_a[name]['status']}})
    ranked = sorted((b for b in per_bag if b['ratio'] is not None), key=lambda b: b['ratio'])
    return {'format': 'dynamic_predictor.fleet.comparison/1',
            'new': new['out'], 'old': old['out'],
            'config_changes': config_changes, 'version_changes': version_changes,
            'groups': groups,
            'only_new': sorted(set(new['groups']) - set(old['groups'])),
            'only_old': sorted(set(old['groups']) - set(new['groups'])),
            'bags': {'compared': len(per_bag), 'tally': tally,
                     'only_new': sorted(set(rows_a) - set(rows_b)),
                     'only_old': sorted(set(rows_b) - set(rows_a)),
                     'most_improved': [b for b in ranked if b['verdict'] == 'better'][
                         :WORST_BAGS],
                     'most_worsened': [b for b in ranked[::-1] if b['verdict'] == 'worse'][
                         :WORST_BAGS], 'all': per_bag},
            'same_within': SAME_WITHIN}


#: configuration changes listed in compare.md (all of them are in compare.json)
CHANGES_LISTED = 12


def compare_markdown(cmp):
    """Return the text of ``compare.md`` for :func:`compare`'s result."""
    lines = [f'# Fleet comparison: {cmp["new"]} (new) vs {cmp["old"]} (old)', '',
             'Verdicts on the RMS position error (max over coordinates): better / worse when '
             f'it changed by more than {100 * cmp["same_within"]:g} %, else same; ratio = new '
             '/ old.', '']
    changes = list(cmp['config_changes'].items())
    if changes:
        more = len(changes) - CHANGES_LISTED
        lines.append('Configuration changes: ' + '; '.join(
            f'{k}: {v["old"]!r} -> {v["new"]!r}' for k, v in changes[:CHANGES_LISTED])
            + (f'; and {more} more (compare.json)' if more > 0 else '') + '.')
    else:
        lines.append('Same configuration.')
    if cmp['version_changes']:
        lines.append('Version changes: ' + '; '.join(
            f'{k}: {v["old"]} -> {v["new"]}' for k, v in cmp['version_changes'].items()) + '.')
    lines.append('')

    def pct(x):
        return '-' if x is None else f'{100 * x:.1f} %'

    def n(x):
        return '-' if x is None else str(x)

    for robot, g in cmp['groups'].items():
        lines += [f'## {robot} ({g["bags"]["old"]} -> {g["bags"]["new"]} bags)', '',
                  '| lead | comparisons old / new | RMS position old | new | ratio | verdict | '
                  'RMS velocity old | new | calibration ratio p95 old | new | '
                  'underestimated old | new |',
                  '|---|---|---|---|---|---|---|---|---|---|---|---|']
        for r in g['leads']:
            c_old, c_new = r['calibration']['old'] or {}, r['calibration']['new'] or {}
            lines.append(
                f'| {r["lead"]} | {n(r["count"]["old"])} / {n(r["count"]["new"])} | '
                f'{_f(r["position_rmse"]["old"])} | {_f(r["position_rmse"]["new"])} | '
                f'{_f(r["ratio"], ".3g")} | **{r["verdict"]}** | '
                f'{_f(r["velocity_rmse"]["old"])} | {_f(r["velocity_rmse"]["new"])} | '
                f'{_ratio(c_old, "ratio_p95")} | {_ratio(c_new, "ratio_p95")} | '
                f'{pct(r["fraction_underestimated"]["old"])} | '
                f'{pct(r["fraction_underestimated"]["new"])} |')
        lines.append('')
    for side in ('only_new', 'only_old'):
        if cmp[side]:
            lines += [f'Robots only in the {side[5:]} run: {", ".join(cmp[side])}.', '']
    b = cmp['bags']
    t = b['tally']
    lines += ['## Bags', '',
              f'{b["compared"]} bags in both runs, each compared at the longest lead both runs '
              f'have: {t["better"]} better, {t["worse"]} worse, {t["same"]} same, '
              f'{t["n/a"]} without comparisons in one of them; {len(b["only_new"])} only in the '
              f'new run, {len(b["only_old"])} only in the old one.', '']
    for title, key in (('Most worsened', 'most_worsened'), ('Most improved', 'most_improved')):
        if b[key]:
            lines += [f'{title}:', '', '| bag | robot | at | old | new | ratio |',
                      '|---|---|---|---|---|---|']
            for x in b[key]:
                lines.append(f'| {x["name"]} | {x["robot"]} | {x["at"]} | {_f(x["old"])} | '
                             f'{_f(x["new"])} | {_f(x["ratio"], ".3g")} |')
            lines.append('')
    return '\n'.join(lines) + '\n'


def write_comparison(new, old, out):
    """Compare two runs' bodies; write ``compare.json`` and ``compare.md`` into ``out``."""
    from dynamic_predictor.replay.result import json_ready as _json_ready

    cmp = _json_ready(compare(new, old))
    out = Path(out)
    (out / 'compare.json').write_text(json.dumps(cmp, indent=1, allow_nan=False) + '\n')
    (out / 'compare.md').write_text(compare_markdown(cmp))
    return cmp
