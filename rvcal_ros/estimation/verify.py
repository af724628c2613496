"""
A calibration judged on poses it did not use: realised error next to the predicted one.

More in docs/modules.md, ``rvcal_ros/estimation/verify.py``.
"""
from __future__ import annotations

import math

import numpy as np

from .accuracy import predicted_residuals
from .residual import rows

KEYS = ('poses', 'rms_mm', 'rms_axis_mm', 'max_mm', 'nominal_rms_mm', 'predicted_rms_mm',
        'noise_rms_mm')


def _rms(x: np.ndarray) -> float:
    return float(math.sqrt(float(np.mean(np.square(x))))) if len(x) else 0.0


def _round(x: float) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError('a verification figure is not finite')
    return round(x, 5)


def held_out(res, q: np.ndarray, setup=None, values=None, baseline=None) -> dict:
    """
    Return the verification figures of poses ``q`` (N, J) not used by calibration ``res``.

    ``setup`` (N,) setup indices or None, ``values`` (N, k) what the instrument measured
    there (mm; None for a fixed ball-bar), ``baseline`` the nominal-robot model of
    :func:`~rvcal_ros.estimation.calibrate.instrument_baseline` (None: no nominal figure).
    """
    if not len(np.atleast_2d(q)):
        return {'poses': 0, **dict.fromkeys(KEYS[1:])}
    return figures(res.calibrated, q, setup, values, baseline, prediction=res)


def verify_captures(res, q: np.ndarray, recorded: list | None, values, baseline,
                    indices: list, roles: list | None = None) -> dict:
    """
    Return the figures of ``role: verify`` captures, as the live and offline calibrations give.

    ``recorded`` the setup each row was captured in (its name, as the pose's frame_id or
    the session log records it; None: not recorded), read against the calibrated model's
    setups: a model of one placement takes any; with several, a row of a setup the model
    lacks (or of none) is left out and listed under ``skipped``. ``indices`` each row's
    position in the pose list (``indices`` of the figures: those evaluated).

    ``roles`` each row's role: a setup with ``register`` captures (a new station the
    recorder named) is judged apart (:func:`station_figures`): its instrument re-fitted
    on those, its verify captures judged after; its figures under ``stations``.
    """
    roles = list(roles) if roles is not None else ['verify'] * len(q)
    new = {r for r, role in zip(recorded or [None] * len(q), roles) if role == REGISTER}
    if new:
        rec = list(recorded)
        mine = np.array([r in new for r in rec], dtype=bool)
        q = np.atleast_2d(np.asarray(q, dtype=float))
        out = verify_captures(res, q[~mine], [r for r, m in zip(rec, mine) if not m],
                              None if values is None else np.asarray(values)[~mine],
                              baseline, [i for i, m in zip(indices, mine) if not m])
        out['stations'] = {
            str(name): station_figures(
                res, q[sel], None if values is None else np.asarray(values)[sel],
                [roles[i] for i in np.flatnonzero(sel)], baseline)
            for name in sorted(new)
            for sel in [np.array([r == name for r in rec], dtype=bool)]}
        return out
    names = res.nominal.setup_names
    setup_index = None
    if res.nominal.n_setups > 1:
        setup_index = [names.index(n) if n in names else None
                       for n in (recorded or [None] * len(q))]
    q = np.atleast_2d(np.asarray(q, dtype=float))
    keep = np.ones(len(q), dtype=bool)
    setup = None
    if setup_index is not None:
        keep = np.array([k is not None for k in setup_index], dtype=bool)
        setup = np.array([k for k in setup_index if k is not None], dtype=int)
    out = held_out(res, q[keep], setup=setup,
                   values=None if values is None else np.asarray(values)[keep],
                   baseline=baseline)
    out['indices'] = [i for i, k in zip(indices, keep) if k]
    if not keep.all():
        out['skipped'] = [i for i, k in zip(indices, keep) if not k]
    return out


REGISTER = 'register'        # the role of a new station's first captures (the recorder's)


def station_figures(res, q: np.ndarray, values, roles: list, baseline=None) -> dict:
    """
    Return a new station's figures: registered on its ``register`` rows, judged on the rest.

    Only the instrument's own parameters re-fitted
    (:func:`rvcal_ros.estimation.register.register`), in the model's first setup;
    ``registered`` the registering captures, ``registration_rms_mm`` what their rows keep
    after it (None: too few to register yet, ``why`` says what it needs), then the
    verify figures of the judged ones (``poses``: how many), the prediction with the
    registration's own uncertainty.
    """
    from .register import register, registered_prediction
    q = np.atleast_2d(np.asarray(q, dtype=float))
    reg = np.array([r == REGISTER for r in roles], dtype=bool)
    one = res.calibrated.n_setups == 1
    S = None if one else np.zeros(len(q), dtype=int)
    sub = (lambda a, m: None if a is None else a[m])
    from ..measurement import placement_word
    out = {'placement': placement_word(res.calibrated), 'registered': int(reg.sum()),
           'registration_rms_mm': None,
           **{'poses': int((~reg).sum()), **dict.fromkeys(KEYS[1:])}}
    w = res.estimator.weights if getattr(res, 'estimator', None) is not None else None
    try:
        fit = register(res.calibrated, q[reg], sub(S, reg), sub(values, reg), w)
        base = (register(baseline, q[reg], sub(S, reg), sub(values, reg), w)
                if baseline is not None else None)
    except (ValueError, np.linalg.LinAlgError) as exc:
        out['why'] = str(exc)
        return out
    out['registration_rms_mm'] = _round(fit.rms_mm)
    if (~reg).any():
        got = figures(fit.model, q[~reg], sub(S, ~reg), sub(values, ~reg),
                      None if base is None else base.model)
        got['predicted_rms_mm'] = _round(_rms(registered_prediction(
            res, fit, q[reg], sub(S, reg), q[~reg], sub(S, ~reg))))
        noise, own = registered_noise(res, fit, q[reg], sub(S, reg), q[~reg], sub(S, ~reg),
                                      sub(values, ~reg))
        got['noise_rms_mm'], got['registration_noise_rms_mm'] = _round(noise), _round(own)
        out.update(got)
    return out


def registered_noise(prediction, fit, q_reg, setup_reg, q, setup=None, values=None
                     ) -> tuple[float, float]:
    """
    Return the RMS (mm) of what is no arm error in judged rows after a registration.

    (the noise model's part on the registered instrument: a new pivot turns the bars,
    and the joints' noise with them; the registration's own noise: its covariance
    through the judged rows). The verdict's realised figure takes both out, its bound
    only the first (:func:`evidence`).
    """
    from .register import registered_prediction
    own = registered_prediction(prediction, fit, q_reg, setup_reg, q, setup, own_part=True)
    return (noise_rms(prediction, q, setup, values, fit.model),
            math.sqrt(float(np.mean(own ** 2))))


def pooled(figs: dict) -> tuple[dict, list, bool]:
    """
    Return what the verdict judges of verify figures: (figures, setups, registered).

    The poses judged at the calibrated placement(s) and those judged at new stations
    (each registered on its own first captures) together: their count, RMS and noise
    RMS pooled; ``setups`` the new stations that gave judged poses; ``registered`` True
    when one did (a ball-bar's poses at a pivot of their own can prove).
    """
    def judged(f):
        return bool(f.get('poses')) and f.get('rms_mm') is not None
    stations = {str(k): f for k, f in (figs.get('stations') or {}).items() if judged(f)}
    at = sorted(stations)
    parts = [f for f in (figs, *stations.values()) if judged(f)]
    if len(parts) == 1:
        return parts[0], at, bool(at)
    n = sum(int(f['poses']) for f in parts)
    if not n:
        return {'poses': 0, 'rms_mm': None}, at, False

    def ms(key):
        return sum(int(f['poses']) * float(f.get(key) or 0.0) ** 2 for f in parts) / n
    return ({'poses': n, 'rms_mm': math.sqrt(ms('rms_mm')),
             'noise_rms_mm': math.sqrt(ms('noise_rms_mm')),
             'registration_noise_rms_mm': math.sqrt(ms('registration_noise_rms_mm'))},
            at, bool(at))


def station_line(name: str, f: dict) -> str:
    """Return one new station's part of the verify line (the status, the reply)."""
    n, word = f['registered'], f.get('placement', 'station')
    if f.get('registration_rms_mm') is None:
        return (f'{word} {name}: registering, {n} capture{"s" if n != 1 else ""} '
                f'({f.get("why", "too few")})')
    line = (f'{word} {name}: registered on {n} captures ({f["registration_rms_mm"]:.4f} mm '
            'RMS left)')
    if f['poses']:
        line += (f', {f["poses"]} judged: realised {f["rms_mm"]:.4f} mm RMS, predicted '
                 f'{f["predicted_rms_mm"]:.4f} mm')
    return line


def figures(calibrated, q: np.ndarray, setup=None, values=None, baseline=None,
            prediction=None) -> dict:
    """
    Return the verification figures of a calibrated model on poses ``q`` (N, J).

    What :func:`held_out` and ``rvcal verify`` (from a result file) both compute:
    ``prediction`` is what :func:`~rvcal_ros.estimation.accuracy.predicted_residuals`
    takes (a calibration, or one rebuilt from a result file; None: no predicted figure).
    ValueError when a figure is not finite.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    if not len(q):
        return {'poses': 0, **dict.fromkeys(KEYS[1:])}
    r = rows(calibrated, q, jacobians=False, setup=setup, values=values).r
    norms = np.linalg.norm(r, axis=1)
    out = {'poses': int(len(q)), 'rms_mm': _round(_rms(norms)),
           'rms_axis_mm': ([_round(x) for x in np.sqrt(np.mean(r ** 2, axis=0))]
                           if r.shape[1] > 1 else None),
           'max_mm': _round(float(norms.max())), 'nominal_rms_mm': None,
           'predicted_rms_mm': None}
    if prediction is not None:
        out['predicted_rms_mm'] = _round(_rms(predicted_residuals(prediction, q, setup)))
        out['noise_rms_mm'] = _round(noise_rms(prediction, q, setup, values))
    if baseline is not None:
        rb = rows(baseline, q, jacobians=False, setup=setup, values=values).r
        out['nominal_rms_mm'] = _round(_rms(np.linalg.norm(rb, axis=1)))
    return out


def noise_rms(prediction, q: np.ndarray, setup=None, values=None, model=None) -> float:
    """
    Return the RMS over poses (mm) of the noise model's part of the rows at poses ``q``.

    The instrument's and the encoders' noise at the calibration's scale (no parameter
    uncertainty, no unexplained floor): what a measured-minus-model figure holds that is
    no error of the calibrated arm. ``model``: the calibrated one with its instrument
    re-registered (None: the calibration's).
    """
    from .residual import Weights
    model = prediction.calibrated if model is None else model
    fitq = getattr(prediction, 'fit', None)
    scale = float(fitq.scale) if fitq is not None else max(float(prediction.sigma_scale),
                                                           1e-3)
    r = rows(model, q, columns=(), setup=setup, values=values)
    w = Weights(model, r.dr_dq, scale=scale)
    return float(math.sqrt(float(np.mean(np.trace(w.noise_variances(), axis1=1,
                                                  axis2=2)))))


def proves(model, setups, registered: bool = False) -> bool:
    """
    Tell whether verify poses at ``setups`` can prove the calibration, not only refute it.

    A ball-bar's row sees a pose's error along the bar only: verify poses at one
    placement leave the error across it unseen, whatever the calibration was fitted on
    (measured: three placements fitted, verify at one of them, "met" while the distance
    error realised 0.12-0.17 mm against 0.1). They prove only from two placements or
    more, or re-registered at a placement of their own (``registered``). Any other
    instrument measures what its accuracy quantity is made of.
    """
    from ..measurement import measurement_of
    if not measurement_of(model).blind_across:
        return True
    return registered or len({s for s in setups if s}) >= 2


def evidence(figs: dict, quantity: str, setups=(), sees_all: bool = True,
             fit: tuple | None = None):
    """
    Return the held-out evidence of verify figures (an Evidence), None without poses.

    Like with like: the noise model's part (``noise_rms_mm``) is taken out of the
    measured-minus-model RMS, leaving the calibrated arm's own error; a distance
    quantity (between two poses, each with its own error) is sqrt(2) times a pose's.
    The noise model is itself known only as well as the calibration's residuals tell
    (``fit``: its chi^2/dof and dof; None: taken as it is): the realised figure takes
    out the noise at the level they say (chi^2/dof, at most the model's), the bound
    only the least noise they allow (chi^2 against its upper 95 % point), so that a
    noise model a little too pessimistic cannot hide an error. The bound: the mean
    square over n poses against chi^2(n)'s lower 5 % point (one degree of freedom per
    pose), that noise then taken out. After a registration (a new station or pivot) the
    realised figure also takes out the registration's own noise
    (``registration_noise_rms_mm``), the bound does not: that error is one draw shared
    by every judged pose, which more poses do not average down.
    """
    from .accuracy import VERDICT_CONFIDENCE, Evidence
    from .stats import chi2_ppf
    n = int(figs.get('poses') or 0)
    if not n or figs.get('rms_mm') is None:
        return None
    ms, noise2 = float(figs['rms_mm']) ** 2, float(figs.get('noise_rms_mm') or 0.0) ** 2
    own2 = float(figs.get('registration_noise_rms_mm') or 0.0) ** 2
    level, least = 1.0, 1.0
    if fit is not None and fit[0] is not None and fit[1] and fit[1] > 0:
        c2, dof = float(fit[0]), float(fit[1])
        level = min(c2, 1.0)
        least = min(c2 * dof / chi2_ppf(VERDICT_CONFIDENCE, dof), 1.0)
    c = math.sqrt(2.0) if quantity == 'distance' else 1.0
    top = n * ms / chi2_ppf(1.0 - VERDICT_CONFIDENCE, n)
    return Evidence(n, c * math.sqrt(max(ms - level * noise2 - own2, 0.0)),
                    c * math.sqrt(max(top - least * noise2, 0.0)),
                    sorted({str(x) for x in setups if x}), sees_all)


def verify_line(figures: dict) -> str:
    """Return the one-line summary of verify figures (the status, the service's reply)."""
    stations = figures.get('stations') or {}
    tail = ''.join(f'; {station_line(k, v)}' for k, v in stations.items())
    n = figures['poses']
    if not n:
        return ('verify: no verify captures' if not stations else
                'verify: no verify captures at the calibrated placement') + tail
    line = (f'verify: {n} pose{"s" if n != 1 else ""} kept out of the fit, realised '
            f'{figures["rms_mm"]:.4f} mm RMS (max {figures["max_mm"]:.4f}), predicted '
            f'{figures["predicted_rms_mm"]:.4f} mm')
    if figures.get('nominal_rms_mm') is not None:
        line += f', nominal robot {figures["nominal_rms_mm"]:.4f} mm'
    return line + tail
