"""
Reading the YAML files users hand to rvcal, with one-line errors that name the file.

YAML text in and out through libyaml when PyYAML has it (about ten times faster than the
pure-Python loader: a model file and a bag's metadata.yaml were a tenth of a calibration).
"""
from __future__ import annotations

from pathlib import Path

import yaml

_Loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
_Dumper = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


def load_yaml(text):
    """yaml.safe_load, through libyaml when available."""
    return yaml.load(text, Loader=_Loader)


def dump_yaml(data, **kw) -> str:
    """yaml.safe_dump, through libyaml when available."""
    return yaml.dump(data, Dumper=_Dumper, **kw)


def read_yaml(path: str | Path, what: str, error: type[Exception] = ValueError):
    """Return the parsed YAML of `path`; `what` names the file in errors ('model file', ...)."""
    p = Path(path)
    if not p.exists():
        raise error(f'{what} not found: {p}')
    if p.is_dir():
        raise error(f'{what} {p} is a folder, not a YAML file')
    try:
        return load_yaml(p.read_text(encoding='utf-8'))
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        where = f' (line {mark.line + 1})' if mark is not None else ''
        raise error(f'{what} {p} is not valid YAML{where}') from None
    except UnicodeDecodeError:
        raise error(f'{what} {p} is not a text file') from None
