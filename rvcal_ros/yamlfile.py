"""Reading the YAML files users hand to rvcal, with one-line errors that name the file."""
from __future__ import annotations

from pathlib import Path

import yaml


def read_yaml(path: str | Path, what: str, error: type[Exception] = ValueError):
    """The parsed YAML of `path`; `what` names the file in errors ('model file', ...)."""
    p = Path(path)
    if not p.exists():
        raise error(f'{what} not found: {p}')
    if p.is_dir():
        raise error(f'{what} {p} is a folder, not a YAML file')
    try:
        return yaml.safe_load(p.read_text(encoding='utf-8'))
    except yaml.YAMLError as e:
        mark = getattr(e, 'problem_mark', None)
        where = f' (line {mark.line + 1})' if mark is not None else ''
        raise error(f'{what} {p} is not valid YAML{where}') from None
    except UnicodeDecodeError:
        raise error(f'{what} {p} is not a text file') from None
