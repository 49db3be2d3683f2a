# SPDX-License-Identifier: Apache-2.0
"""The node's health from its counters over a sliding window (no ROS)."""

import collections

OK, WARN, ERROR, STALE = 0, 1, 2, 3      # the levels of diagnostic_msgs/DiagnosticStatus
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}
# counters whose rate (per joint state arriving) makes the level WARN, by what they say
PROBLEMS = {
    'dropped': ('dropped_joint_states',),
    'invalid': ('invalid_joint_states', 'implausible_joint_states', 'stamp_backwards',
                'stamp_future', 'stamp_jumps', 'missing_odometry'),
    'stale commands': ('stale_commands', 'commands_ahead'),
    'failed': ('failed_predictions', 'non_finite_predictions', 'implausible_predictions'),
    'inaccurate': ('inaccurate_predictions',),
}


class DiagnosticsWindow:
    """The level of the node's health from its counters over the last ``window`` seconds.

    :meth:`update` takes the (cumulative) counters at an instant; the level is computed from
    their increase since the snapshot ``window`` seconds earlier -- what happens now, not what
    happened once:

    * ``STALE``: no joint state arrived in the window;
    * ``ERROR``: joint states arrived and none was predicted (published);
    * ``WARN``: the share of arriving joint states that were dropped, invalid, predicted with
      a stale command, failed or withheld as inaccurate (each kind of :data:`PROBLEMS` on
      its own) is above ``warn_ratio``, or feed-forwards failed;
    * ``OK`` otherwise.

    The message says why, with the counts of the window.
    """

    def __init__(self, window, warn_ratio):
        if not (window > 0 and 0 < warn_ratio <= 1):
            raise ValueError('window must be positive and warn_ratio in (0, 1]')
        self.window = float(window)
        self.warn_ratio = float(warn_ratio)
        self._snapshots = collections.deque()

    def update(self, now, counters):
        """Return ``(level, message, window_counts)`` with the counters at ``now`` (seconds)."""
        snaps = self._snapshots
        snaps.append((now, dict(counters)))
        # the baseline: the newest snapshot at least `window` old (else the oldest one)
        while len(snaps) > 1 and snaps[1][0] <= now - self.window:
            snaps.popleft()
        t_base, base = snaps[0]
        span = max(now - t_base, 0.0)
        d = {k: counters.get(k, 0) - base.get(k, 0) for k in counters}
        arrived = d.get('joint_states', 0) + d.get('dropped_joint_states', 0)
        published = d.get('predictions', 0)
        if span <= 0.0:      # the first update: nothing to compare with yet
            return OK, 'starting', d
        if arrived == 0:
            return STALE, f'no joint state in the last {span:.1f} s', d
        if published == 0:
            reasons = sorted(((v, k) for k, v in d.items() if v > 0 and k not in (
                'joint_states', 'commands', 'odometry')), reverse=True)[:3]
            why = ', '.join(f'{k} {v}' for v, k in reasons) or 'no reason counted'
            return ERROR, (f'{arrived} joint states in the last {span:.1f} s, none predicted '
                           f'({why})'), d
        warnings = []
        for name, keys in PROBLEMS.items():
            n = sum(d.get(k, 0) for k in keys)
            if n > self.warn_ratio * arrived:
                warnings.append(f'{name} {n}/{arrived}')
        if d.get('feedforward_failures', 0) > 0:
            warnings.append(f'feed-forward failures {d["feedforward_failures"]}')
        rate = published / span
        if warnings:
            return WARN, (f'in the last {span:.1f} s: ' + ', '.join(warnings)
                          + f' (predicting {rate:.0f}/s)'), d
        return OK, f'predicting {rate:.0f} joint states/s', d
