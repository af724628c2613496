"""
The calibration report figure (`rvcal report`) and the planner's coverage plot.

Panels: residuals before / after per pose (rejected poses marked), per-joint coverage
against the limits, the correlation matrix, the std of each parameter against its target,
and the predicted distance error per captured pose (the RMS predicted 1-sigma error of the
distances from that pose's ball centre to every other one) against the target accuracy,
with the verdict.
Keys missing from the result file leave their panel with 'not in result file'.
Matplotlib is imported lazily with the Agg backend (no display needed).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ModelError
from ..yamlfile import read_yaml

DEFAULT_TARGET_DEG = 0.02        # std target for angle parameters when none is given
DEFAULT_TARGET_MM = 0.05         # ... and for lengths


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def load_result(path: str | Path) -> dict:
    p = Path(path)
    data = read_yaml(p, 'result file', ModelError)
    if not isinstance(data, dict) or 'rvcal_result' not in data:
        raise ModelError(f'{p} is not an rvcal result file (no rvcal_result key)')
    return data


def _missing(ax, title: str, what: str = 'not in result file') -> None:
    ax.set_title(title)
    ax.text(0.5, 0.5, what, ha='center', va='center', transform=ax.transAxes,
            color='grey')
    ax.set_xticks([])
    ax.set_yticks([])


def plot_coverage(ax, names, limits, low, high, fraction=None,
                  title: str = 'Joint coverage against limits', units=None) -> None:
    """
    Draw horizontal bars: grey the joint limits, blue the range swept.

    In file units: ``units`` (one per joint, 'deg' or 'mm'; None: all deg) label the axis.
    """
    y = np.arange(len(names))
    lim = np.asarray(limits, dtype=float)
    ax.barh(y, lim[:, 1] - lim[:, 0], left=lim[:, 0], color='0.85', label='limits')
    lo, hi = np.asarray(low, float), np.asarray(high, float)
    ax.barh(y, hi - lo, left=lo, height=0.5, color='tab:blue',
            label='swept min..max (% = share of range, gaps removed)')
    if fraction is not None:
        for yi, f, h in zip(y, fraction, lim[:, 1]):
            ax.text(h, yi, f' {100 * f:.0f}%', va='center', fontsize=8)
    ax.set_yticks(y)
    units = list(units) if units is not None else ['deg'] * len(names)
    ax.set_yticklabels([n if u == 'deg' else f'{n} (mm)' for n, u in zip(names, units)])
    ax.invert_yaxis()
    ax.set_xlabel('mm' if units and 'deg' not in units else
                  'deg (mm: the joints marked mm)' if 'mm' in units else 'deg')
    ax.set_title(title)
    ax.legend(loc='lower right', fontsize=7)


def write_coverage_plot(path, cov, title: str = 'Joint coverage against limits') -> None:
    """PNG of a :class:`rvcal_ros.planning.plan.Coverage`."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 0.5 * len(cov.joint_names) + 1.5))
    plot_coverage(ax, cov.joint_names, cov.limits, cov.low, cov.high, cov.fraction, title,
                  cov.units)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _residual_panel(ax, res: dict, poses: dict) -> None:
    before, after = res.get('before_per_pose'), res.get('after_per_pose')
    if before is None and after is None:
        _missing(ax, 'Residuals per pose',
                 'per-pose residuals not in result file\n' + ', '.join(
                     f'{k}: {v:.4g}' for k, v in res.items() if isinstance(v, (int, float))))
        return
    rejected = set(int(i) for i in (poses.get('rejected') or []))
    for vals, lab, col in ((before, 'before', 'tab:orange'), (after, 'after', 'tab:blue')):
        if vals is None:
            continue
        v = np.abs(np.asarray(vals, dtype=float))
        kept = np.array([i not in rejected for i in range(len(v))], dtype=bool)
        kept &= np.isfinite(v)                   # null: a pose skipped before calibrating
        rms = np.sqrt(np.mean(v[kept] ** 2)) if kept.any() else float('nan')
        ax.semilogy(np.arange(len(v)), np.maximum(v, 1e-6), 'o', ms=3, color=col,
                    label=f'{lab} (RMS of used poses {rms:.3g} mm)')
        rej = [i for i in rejected if i < len(v)]
        if rej:
            ax.semilogy(rej, np.maximum(v[rej], 1e-6), 'x', ms=8, color='red',
                        label='rejected' if lab == 'after' or after is None else None)
    ax.set_xlabel('pose index')
    ax.set_ylabel('|residual| mm')
    ax.set_title('Residuals per pose')
    ax.legend(fontsize=7)


def _coverage_panel(ax, data: dict, session_cov) -> None:
    if session_cov is not None:
        c = session_cov
        plot_coverage(ax, c.joint_names, c.limits, c.low, c.high, c.fraction,
                      'Joint coverage of the session', c.units)
        return
    cov = data.get('coverage')
    joints = (data.get('model') or {}).get('joints') or []
    limits = {j.get('name'): j.get('limits') for j in joints if isinstance(j, dict)}
    if not isinstance(cov, dict) or not cov:
        _missing(ax, 'Joint coverage')
        return
    names, lim, lo, hi, fr, units = [], [], [], [], [], []
    for n, c in cov.items():
        if not isinstance(c, dict) or n not in limits or limits[n] is None:
            continue
        unit = 'mm' if 'min_mm' in c else 'deg'
        try:
            a, b = float(c.get(f'min_{unit}', c.get('min'))), float(c.get(f'max_{unit}',
                                                                          c.get('max')))
        except (TypeError, ValueError):
            continue
        names.append(n)
        units.append(unit)
        lim.append(limits[n])
        lo.append(a)
        hi.append(b)
        fr.append(float(c.get('fraction', (b - a) / (limits[n][1] - limits[n][0]))))
    if not names:
        _missing(ax, 'Joint coverage', 'coverage in result file not readable')
        return
    plot_coverage(ax, names, lim, lo, hi, fr, units=units)


def _correlation_panel(fig, ax, data: dict) -> None:
    corr = data.get('correlation')
    if not isinstance(corr, dict) or 'matrix' not in corr:
        _missing(ax, 'Correlation matrix')
        return
    m = np.asarray(corr['matrix'], dtype=float)
    names = corr.get('names') or [str(i) for i in range(len(m))]
    im = ax.imshow(m, vmin=-1, vmax=1, cmap='RdBu_r')
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=90, fontsize=6)
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names, fontsize=6)
    ax.set_title('Correlation matrix')
    fig.colorbar(im, ax=ax, fraction=0.046)


def _target(name: str, targets) -> float:
    angle = name.rsplit('.', 1)[-1] in ('theta_offset', 'alpha', 'beta')
    default = DEFAULT_TARGET_DEG if angle else DEFAULT_TARGET_MM
    if isinstance(targets, dict):
        return float(targets.get(name, default))
    if targets is not None:
        return float(targets)
    return default


def _std_panel(ax, data: dict, targets) -> None:
    params = data.get('parameters')
    if not isinstance(params, dict) or not params:
        _missing(ax, 'Parameter std against target')
        return
    names, ratio, labels, held = [], [], [], []
    for n, p in params.items():
        if not isinstance(p, dict):
            continue
        std = p.get('std')
        names.append(n)
        is_held = p.get('status') == 'held' or std is None
        held.append(is_held)
        s = float(std) if std is not None else 0.0
        t = _target(n, targets)
        ratio.append(s / t if t > 0 and not is_held else np.nan)
        unit = 'deg' if n.rsplit('.', 1)[-1] in ('theta_offset', 'alpha', 'beta') else 'mm'
        labels.append('held' if is_held else f'{s:.3g} / {t:.3g} {unit}')
    y = np.arange(len(names))
    r = np.asarray(ratio, dtype=float)
    colours = ['tab:green' if x <= 1 else 'tab:red' for x in np.nan_to_num(r, nan=0)]
    ax.barh(y, np.nan_to_num(r, nan=0.0), color=colours)
    ax.axvline(1.0, color='k', lw=1, ls='--')
    for yi, lab in zip(y, labels):
        ax.text(0, yi, ' ' + lab, va='center', fontsize=7)
    ax.set_yticks(y)
    ax.set_yticklabels(names, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel('std / target')
    ax.set_title('Parameter std against target')


def _accuracy_panel(ax, data: dict, target_mm: float | None) -> None:
    acc = data.get('accuracy')
    what = 'position' if isinstance(acc, dict) and 'position_rms_mm' in acc else 'distance'
    if not isinstance(acc, dict) or f'{what}_rms_mm' not in acc:
        _missing(ax, 'Predicted distance error per pose')
        return
    per = acc.get('per_pose_mm')
    verdict = data.get('verdict') if isinstance(data.get('verdict'), dict) else {}
    target = target_mm if target_mm is not None else verdict.get('target_mm')
    rms = float(acc[f'{what}_rms_mm'])
    words = {'linear': 'first order', 'bootstrap': 'bootstrap'}
    method = words.get(acc.get('method'), acc.get('method'))
    title = (f'Predicted {what} error per pose: {rms:.3g} mm RMS '
             f'({method}, {acc.get("source", "captured")} poses)')
    if not isinstance(per, list) or not per:
        _missing(ax, title, f'{rms:.3g} mm RMS over {acc.get("poses", "?")} poses '
                 '(no per-pose figures in the result file)')
        return
    v = np.asarray(per, dtype=float)
    x = np.arange(len(v))
    ok = v <= target if target is not None else np.ones(len(v), dtype=bool)
    if ok.any():
        ax.bar(x[ok], v[ok], color='tab:green',
               label='within target' if target is not None else None)
    if (~ok).any():
        ax.bar(x[~ok], v[~ok], color='tab:red', label='above target')
    ax.axhline(rms, color='k', lw=1, label=f'RMS {rms:.3g} mm')
    if target is not None:
        ax.axhline(float(target), color='k', lw=1, ls='--', label=f'target {target:g} mm')
    ax.set_xlabel('pose (of the poses the prediction is over)')
    ax.set_ylabel('mm (1 sigma)')
    ax.legend(fontsize=7, loc='lower right')
    line = verdict.get('line')
    if line:
        import textwrap
        title += '\n' + '\n'.join(textwrap.wrap(line, 140))     # led by its status
    ax.set_title(title, fontsize=8)


def write_report(result: dict | str | Path, out: str | Path, session_q=None,
                 targets=None, target_accuracy: float | None = None) -> Path:
    """Write the report PNG (or PDF, by suffix). session_q: (N, J) rad poses, optional."""
    data = load_result(result) if not isinstance(result, dict) else result
    session_cov = None
    if session_q is not None and isinstance(data.get('model'), dict):
        from ..model import model_from_dict
        from ..planning.plan import coverage
        session_cov = coverage(model_from_dict(data['model'], 'result model'), session_q)
    if targets is None:
        targets = data.get('target_std')
    plt = _plt()
    fig = plt.figure(figsize=(13, 14))
    grid = fig.add_gridspec(3, 2, height_ratios=[1, 1, 0.7])
    axes = np.array([[fig.add_subplot(grid[r, c]) for c in range(2)] for r in range(2)])
    _residual_panel(axes[0, 0], data.get('residuals_mm') or {}, data.get('poses') or {})
    _coverage_panel(axes[0, 1], data, session_cov)
    _correlation_panel(fig, axes[1, 0], data)
    _std_panel(axes[1, 1], data, targets)
    _accuracy_panel(fig.add_subplot(grid[2, :]), data, target_accuracy)
    name = (data.get('model') or {}).get('name', '')
    fig.suptitle(f'rvcal calibration report {name}')
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
