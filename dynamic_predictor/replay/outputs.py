# SPDX-License-Identifier: Apache-2.0
"""Replay outputs: the predictions bag (streaming sink), ``summary.json``, plots, progress bar.

Predicted topics (rosbag2 directory, MCAP storage, log time = the sample's log time):

* ``/dynamic_predictor/predicted_joint_states`` (sensor_msgs/JointState): the one-step
  prediction, stamped at the predicted time (the next sample); ``effort`` is the applied
  joint torque there when the predictor reports it.
* ``/dynamic_predictor/predicted_trajectory`` (trajectory_msgs/JointTrajectory): the horizon
  prediction, stamped at its start, one point per recorded sample time within the horizon.
* ``/dynamic_predictor/predicted_odom`` (nav_msgs/Odometry, floating base only): the one-step
  base prediction (twist in the base frame).
"""

import json
import math
import platform
import sys
import textwrap
import time

import numpy as np

from dynamic_predictor.msgs.conversions import ConfigurationMap

from .writer import BagWriter, joint_state_msg, joint_trajectory_msg, odometry_msg

__all__ = ['PredictionBagSink', 'ProgressBar', 'write_summary', 'make_plots', 'versions',
           'PREDICTED_JOINT_STATES', 'PREDICTED_TRAJECTORY', 'PREDICTED_ODOM']

PREDICTED_JOINT_STATES = '/dynamic_predictor/predicted_joint_states'
PREDICTED_TRAJECTORY = '/dynamic_predictor/predicted_trajectory'
PREDICTED_ODOM = '/dynamic_predictor/predicted_odom'


class PredictionBagSink:
    """A ``sink`` for :func:`~dynamic_predictor.replay.replay` writing the predicted topics."""

    def __init__(self, path, model):
        self.model = model
        self.names = list(model.joint_names)
        topics = {PREDICTED_JOINT_STATES: 'sensor_msgs/msg/JointState',
                  PREDICTED_TRAJECTORY: 'trajectory_msgs/msg/JointTrajectory'}
        if model.floating_base:
            topics[PREDICTED_ODOM] = 'nav_msgs/msg/Odometry'
        self.writer = BagWriter(path, topics)
        self.store = self.writer.store
        self.cmap = ConfigurationMap(model)

    def __call__(self, rec):
        """Write one :class:`~dynamic_predictor.replay.PredictionRecord`."""
        m, st = self.model, self.store
        log_ns = rec.log_ns if rec.log_ns else rec.stamp_ns(rec.t0)
        if rec.one_step is not None:
            t1, q, v, tau = rec.one_step
            self.writer.write(PREDICTED_JOINT_STATES, log_ns, joint_state_msg(
                st, rec.stamp_ns(t1), self.names, self.cmap.joints_q(q), self.cmap.joints_v(v),
                () if tau is None else tau))
            if m.floating_base:
                self.writer.write(PREDICTED_ODOM, log_ns,
                                  odometry_msg(st, rec.stamp_ns(t1), q[:7], v[:6]))
        if rec.horizon is not None:
            times, qs, vs = rec.horizon
            points = [(t - rec.t0, self.cmap.joints_q(q), self.cmap.joints_v(v), (),
                       ()) for t, q, v in zip(times, qs, vs)]
            self.writer.write(PREDICTED_TRAJECTORY, log_ns,
                              joint_trajectory_msg(st, rec.stamp_ns(rec.t0), self.names,
                                                   points))

    def close(self):
        """Finish the bag."""
        self.writer.close()

    @property
    def counts(self):
        """Messages written per topic."""
        return dict(self.writer.counts)


def versions():
    """Return the versions of the software a result depends on."""
    from importlib import metadata

    out = {'python': platform.python_version()}
    for mod, dist in (('dynamic_predictor', 'dynamic_predictor'), ('numpy', 'numpy'),
                      ('scipy', 'scipy'), ('pinocchio', 'pin'), ('rosbags', 'rosbags'),
                      ('mcap', 'mcap')):
        try:
            out[mod] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            try:
                out[mod] = str(getattr(__import__(mod), '__version__', 'unknown'))
            except ImportError:  # a missing optional package is recorded, not fatal
                out[mod] = 'not installed'
    return out


def write_summary(path, result, extra=None):
    """Write ``summary.json``: the result plus versions and ``extra`` (e.g. output files)."""
    body = {'format': 'dynamic_predictor.replay.summary/1', 'versions': versions(),
            'created_unix': time.time()}
    body.update(result.to_dict())
    if extra:
        body.update(extra)
    with open(path, 'w') as fh:
        json.dump(body, fh, indent=1, allow_nan=False)
        fh.write('\n')
    return path


def make_plots(result, out_dir, worst=3):
    """Write PNG figures of ``result`` into ``out_dir``; return their paths.

    ``error_vs_horizon.png``: RMS position and velocity error per coordinate against the lead
    time (one step and the mean lead of every lead bin). ``calibration.png``: the actual
    against the estimated error of every comparison (max-norms; log-log, with the line
    ``actual = estimated``; below it the estimate bounds the error), per lead bin -- when the
    predictions carried error estimates (:func:`calibration_figure`). ``traces_one_step.png`` /
    ``traces_horizon.png``: predicted vs recorded positions of the ``worst`` joints (largest
    one-step RMS error) over the traced samples.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    coords = result.coordinates
    # error vs horizon
    leads, pos, vel = [], [], []
    one = result.one_step
    if one and one['position']['count']:
        leads.append(one['mean_lead'])
        pos.append(one['position']['rmse'])
        vel.append(one['velocity']['rmse'])
    for h in result.horizon:
        if h['position']['count']:
            leads.append(h['mean_lead'])
            pos.append(h['position']['rmse'])
            vel.append(h['velocity']['rmse'])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    if leads:
        order = np.argsort(leads)
        L = np.asarray(leads)[order]
        for arr, ax, label in ((pos, axes[0], 'position'), (vel, axes[1], 'velocity')):
            A = np.asarray(arr, dtype=float)[order]
            for c, name in enumerate(coords):
                ax.loglog(L, np.maximum(A[:, c], 1e-17), marker='o', ms=3, label=name)
            ax.set_xlabel('lead time [s]')
            ax.set_ylabel(f'RMS {label} error')
            ax.grid(True, which='both', alpha=0.3)
        axes[1].legend(fontsize=6, ncol=2)
    fig.suptitle(textwrap.shorten(f'{result.robot}, torque {result.torque_source}: '
                                  f'{result.predictor}', 150), fontsize=8)
    fig.tight_layout()
    p = out_dir / 'error_vs_horizon.png'
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    if result.calibrated:
        p = out_dir / 'calibration.png'
        calibration_figure(result.statistics, p, title=f'{result.robot}: {result.predictor}')
        paths.append(p)
    # traces of the worst joints
    tr = result.traces
    names = tr.get('joints', [])
    if len(tr.get('t', [])) and names:
        err = np.sqrt(np.mean((tr['q_pred'] - tr['q_rec']) ** 2, axis=0))
        picks = list(np.argsort(err)[::-1][:worst])
        for key_t, key_rec, key_pred, fname, what in (
                ('t', 'q_rec', 'q_pred', 'traces_one_step.png', 'one step'),
                ('t_h', 'qh_rec', 'qh_pred', 'traces_horizon.png', 'full horizon')):
            if not len(tr[key_t]):
                continue
            fig, axes = plt.subplots(len(picks), 2, figsize=(11, 2.4 * len(picks)),
                                     squeeze=False)
            for row, j in enumerate(picks):
                t = tr[key_t]
                axes[row, 0].plot(t, tr[key_rec][:, j], label='recorded')
                axes[row, 0].plot(t, tr[key_pred][:, j], '--', label='predicted')
                axes[row, 0].set_ylabel(f'{names[j]} [rad]')
                axes[row, 1].semilogy(t, np.maximum(np.abs(tr[key_pred][:, j]
                                                           - tr[key_rec][:, j]), 1e-17))
                axes[row, 1].set_ylabel('|error|')
            axes[0, 0].legend(fontsize=7)
            axes[-1, 0].set_xlabel('predicted time [s]')
            axes[-1, 1].set_xlabel('predicted time [s]')
            fig.suptitle(f'{result.robot}: {what} predictions, worst joints', fontsize=9)
            fig.tight_layout()
            p = out_dir / fname
            fig.savefig(p, dpi=100)
            plt.close(fig)
            paths.append(p)
    return paths


def calibration_figure(statistics, path, title=''):
    """Write the calibration figure of :class:`~.stats.ReplayStatistics` to ``path``.

    Two panels (position, velocity): every comparison of a prediction with the recording as
    a point at (estimated error, actual error) -- the cells of the calibration statistics'
    joint histogram, marker area growing with the count -- coloured by lead bin (the one
    step in black), log-log, with the line ``actual = estimated``: points above it are
    comparisons whose error the estimate did not bound. Comparisons at or below the
    calibration floor (grey band) do not judge the estimate and are not in the legend's
    ratios.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    st = statistics
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    cmap = plt.get_cmap('viridis')
    lo, hi = math.inf, -math.inf
    for ax, what, one, per_bin in ((axes[0], 'position', st.one_cal_q, st.cal_q),
                                   (axes[1], 'velocity', st.one_cal_v, st.cal_v)):
        series = [('one step', one, 0, 'black')]
        for i, c in enumerate(st.checkpoints):
            series.append((f'lead {c * 1e3:g} ms', per_bin, i,
                           cmap(i / max(1, len(st.checkpoints) - 1))))
        for label, cal, row, color in series:
            e, a, n = cal.cells(row)
            good = np.isfinite(e) & np.isfinite(a) & (e > 0) & (a > 0)
            if not good.any():
                continue
            e, a, n = e[good], a[good], n[good]
            s = cal.summary(row)
            text = (f'{label}: p95 ratio {s["ratio_p95"]:.2g}, under '
                    f'{100 * s["fraction_underestimated"]:.1f} %' if s['count']
                    else f'{label}: none above the floor')
            ax.scatter(e, a, s=8 + 12 * np.log10(n), color=color, alpha=0.6, label=text)
            lo, hi = min(lo, e.min(), a.min()), max(hi, e.max(), a.max())
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xlabel(f'estimated {what} error (max-norm)')
        ax.set_ylabel(f'actual {what} error (max-norm)')
        ax.grid(True, which='both', alpha=0.3)
    if lo < hi:
        for ax, floor in zip(axes, st.calibration_floor):
            ax.plot([lo / 2, hi * 2], [lo / 2, hi * 2], 'r--', lw=1, label='actual = estimated')
            if floor > 0:
                ax.axhspan(min(lo / 2, floor), floor, color='0.5', alpha=0.15, lw=0,
                           label=f'at or below the floor {floor:.0e}: not judged')
            ax.legend(fontsize=6)
    fig.suptitle(textwrap.shorten(f'error estimate calibration: {title}', 150), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


class ProgressBar:
    """A minimal progress bar on stderr (only when stderr is a TTY, unless ``force``)."""

    def __init__(self, stream=None, enabled=None, width=30, min_interval=0.1):
        self.stream = stream or sys.stderr
        if enabled is None:
            enabled = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.enabled = enabled
        self.width = width
        self.min_interval = min_interval
        self._last = -math.inf
        self._start = time.perf_counter()
        self._done = False

    def __call__(self, fraction, samples, bag_seconds=None):
        """Redraw (at most every ``min_interval`` seconds, and at 100 %).

        Shows the fraction of the bag, the samples replayed, their rate and (given the bag
        time replayed, ``bag_seconds``) the rate as x real time.
        """
        if not self.enabled or self._done:
            return
        now = time.perf_counter()
        if now - self._last < self.min_interval and fraction < 1.0:
            return
        self._last = now
        n = int(round(self.width * fraction))
        elapsed = max(now - self._start, 1e-9)
        rate = samples / elapsed
        xrt = '' if bag_seconds is None else f' {bag_seconds / elapsed:6.2f}x real time'
        self.stream.write(f'\r[{"#" * n}{"." * (self.width - n)}] {100 * fraction:5.1f}% '
                          f'{samples} samples {rate:8.0f}/s{xrt}')
        if fraction >= 1.0:
            self.stream.write('\n')
            self._done = True
        self.stream.flush()
