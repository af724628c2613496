"""
Reachable samples computed once per model: an in-process memo and a cache on disk.

The placement advice (:func:`rvcal_ros.planning.placements.advise_next`) samples the
reachable set of some tens of candidate placements; that sampling is ~80 % of a UR5e
``rvcal calibrate`` (1.6 of 2.7 s) and depends only on the nominal model, the
placements, the sample size and the random generator's state, never on what was
captured. So :func:`cached` keeps it, keyed by a SHA-256 of all of those (the model's
file content and parameter vector, the placements, the sizes, the generator's state
and :data:`VERSION`), with the generator's state after the call: a hit returns the same
samples and leaves the generator where the computation would have, so the advice is
the same with and without the cache, bit for bit.

On disk: ``$RVCAL_CACHE_DIR`` (default ``$XDG_CACHE_HOME/rvcal``, else
``~/.cache/rvcal``), one ``.npz`` per entry (a UR5e's candidates: ~0.4 MB), written to
a temporary file then renamed (a reader never sees half a file). ``RVCAL_CACHE_DIR=off``
(or an empty value) keeps it in memory only; a directory that cannot be written, or an
entry that cannot be read, is skipped silently: the cache only ever saves time.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

VERSION = 1          # bump when the sampling changes what it returns
MEMO_ENTRIES = 16
_memo: dict[str, tuple[list[np.ndarray], dict]] = {}


def cache_dir() -> Path | None:
    """Return the cache directory, or None (kept in memory only)."""
    env = os.environ.get('RVCAL_CACHE_DIR')
    if env is not None:
        return None if env.strip() in ('', 'off') else Path(env)
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'),
                                                            '.cache')
    return Path(base) / 'rvcal'


def key(kind: str, model, rng: np.random.Generator, *arrays, **values) -> str:
    """Return the entry's key: what the computation depends on, hashed."""
    h = hashlib.sha256()
    h.update(f'{kind}:{VERSION}'.encode())
    h.update(json.dumps(model.to_dict(), sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(model.vector, dtype=float).tobytes())
    h.update(json.dumps(rng.bit_generator.state, sort_keys=True, default=str).encode())
    for a in arrays:
        a = np.ascontiguousarray(a, dtype=float)
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(values, sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def _load(path: Path) -> tuple[list[np.ndarray], dict] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            count = int(z['count'])
            out = [np.array(z[f's{i}']) for i in range(count)]
            state = json.loads(str(z['state']))
        return out, state
    except Exception:  # noqa: BLE001 - a damaged or foreign file: recompute
        return None


def _save(path: Path, samples: list[np.ndarray], state: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix='.tmp')
        with os.fdopen(fd, 'wb') as f:
            np.savez(f, count=np.array(len(samples)), state=np.array(json.dumps(state)),
                     **{f's{i}': s for i, s in enumerate(samples)})
        os.replace(tmp, path)
    except OSError:
        try:
            os.unlink(tmp)
        except (OSError, UnboundLocalError):
            pass


def cached(name: str, rng: np.random.Generator,
           compute: Callable[[], list[np.ndarray]]) -> list[np.ndarray]:
    """
    Return ``compute()`` (a list of arrays) for the entry ``name`` (see :func:`key`).

    The generator ``rng`` is left in the state the computation leaves it in, hit or miss.
    """
    hit = _memo.get(name)
    where = cache_dir()
    path = None if where is None else where / f'{name}.npz'
    if hit is None and path is not None and path.is_file():
        hit = _load(path)
    if hit is not None:
        samples, state = hit
        rng.bit_generator.state = state
        _remember(name, samples, state)
        return [s.copy() for s in samples]
    samples = compute()
    state = rng.bit_generator.state
    _remember(name, samples, state)
    if path is not None:
        _save(path, samples, state)
    return [s.copy() for s in samples]


def _remember(name: str, samples: list[np.ndarray], state: dict) -> None:
    if name not in _memo and len(_memo) >= MEMO_ENTRIES:
        _memo.pop(next(iter(_memo)))
    _memo[name] = ([np.array(s) for s in samples], state)


def clear_memo() -> None:
    """Forget the in-process entries (the disk's stay)."""
    _memo.clear()
