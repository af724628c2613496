"""
The package's layers hold: no import cycle among rvcal_ros's first-level packages.

Every import counts, those deferred into a function body too (an import moved inside a
function hides a cycle, it does not break it). A first-level package may import only
the packages of a lower layer.
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / 'rvcal_ros'

# lowest first; a package imports only packages of lower layers (none of its own layer)
LAYERS = [
    {'errors', 'geometry', 'yamlfile', 'joint_check'},
    {'bag'},
    {'model'},
    {'measurement'},
    {'estimation'},
    {'poses', 'planning'},
    {'output'},
    {'compensation', 'simulate', 'pipeline'},
    {'nodes'},
    {'cli'},
]


def _first_level(dotted: str) -> str | None:
    parts = dotted.split('.')
    return parts[1] if parts[0] == 'rvcal_ros' and len(parts) > 1 else None


def import_edges(root: Path = ROOT) -> dict[str, set[str]]:
    """Return {package: {packages it imports}} over every import of every file."""
    edges: dict[str, set[str]] = {}
    for f in sorted(root.rglob('*.py')):
        rel = f.relative_to(root.parent).with_suffix('')
        mod = list(rel.parts)
        package = mod[:-1]                 # what a relative import's first dot names
        src = mod[1] if len(mod) > 1 else None
        if src is None or src == '__init__':
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[:len(package) - (node.level - 1)]
                    targets.append('.'.join(base + ([node.module] if node.module else [])))
                else:
                    targets.append(node.module or '')
            elif isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            for t in targets:
                dst = _first_level(t)
                if dst is not None and dst != src:
                    edges.setdefault(src, set()).add(dst)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Return the strongly connected components of more than one package (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def module_edges(root: Path = ROOT) -> dict[str, set[str]]:
    """Return {module: {modules of the package it imports}}, deferred imports included."""
    mods = {}
    for f in root.rglob('*.py'):
        parts = list(f.relative_to(root.parent).with_suffix('').parts)
        mods['.'.join(parts[:-1] if parts[-1] == '__init__' else parts)] = f
    edges: dict[str, set[str]] = {}
    for m, f in mods.items():
        package = m.split('.') if f.name == '__init__.py' else m.split('.')[:-1]
        for node in ast.walk(ast.parse(f.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[:len(package) - (node.level - 1)]
                    t = '.'.join(base + ([node.module] if node.module else []))
                else:
                    t = node.module or ''
                targets += [t] + [f'{t}.{a.name}' for a in node.names]
            elif isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            for t in targets:
                # a package's __init__ gathering its own modules is not a cycle
                if t in mods and t != m and not (f.name == '__init__.py'
                                                 and t.startswith(m + '.')):
                    edges.setdefault(m, set()).add(t)
    return edges


def test_the_cycle_finder_sees_a_deferred_import(tmp_path):
    pkg = tmp_path / 'rvcal_ros'
    for name, body in (('a', 'from ..b import x\n'),
                       ('b', 'def f():\n    from ..a.m import y\n')):
        (pkg / name).mkdir(parents=True)
        (pkg / name / '__init__.py').write_text(body)
    (pkg / 'a' / 'm.py').write_text('y = 1\n')
    assert cycles(import_edges(pkg)) == [['a', 'b']]


def test_no_package_cycles():
    assert cycles(import_edges()) == []


def test_no_module_cycles():
    """Within a package too: no two modules that import each other, however deferred."""
    assert cycles(module_edges()) == []


def test_every_import_goes_down_the_layers():
    rank = {p: i for i, layer in enumerate(LAYERS) for p in layer}
    packages = {p.stem if p.is_file() else p.name for p in ROOT.iterdir()
                if (p.suffix == '.py' and p.name != '__init__.py')
                or (p.is_dir() and (p / '__init__.py').is_file())}
    assert packages == set(rank), 'a first-level package without a layer'
    wrong = sorted(f'{a} -> {b}' for a, bs in import_edges().items() for b in bs
                   if rank[b] >= rank[a])
    assert wrong == []


def test_the_model_file_keys_are_the_measurement_types():
    from rvcal_ros.measurement import TYPES
    from rvcal_ros.model import INSTRUMENT_KEYS
    assert list(TYPES) == list(INSTRUMENT_KEYS)
    for name, t in TYPES.items():
        assert t.keys == INSTRUMENT_KEYS[name]


def test_every_bad_input_class_is_in_the_errors_module():
    """One module holds the tree; a module of its own never defines an RvcalError."""
    found = []
    for f in sorted(ROOT.rglob('*.py')):
        if f == ROOT / 'errors.py':
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ClassDef):
                bases = {getattr(b, 'id', getattr(b, 'attr', '')) for b in node.bases}
                if any(b.endswith('Error') or b in ('Exception', 'RvcalError') for b in bases) \
                        and not _private_signal(node):
                    found.append(f'{f.relative_to(ROOT)}: {node.name}')
    assert found == []


# signals between two functions of one module, not bad input: they stay with the module
PRIVATE_SIGNALS = {'SessionLogDown', 'BadBlock', '_Cut', 'DemoFailure', 'NoAnswer'}


def _private_signal(node) -> bool:
    return node.name in PRIVATE_SIGNALS and all(
        getattr(b, 'id', '') == 'Exception' or getattr(b, 'id', '') == 'RuntimeError'
        for b in node.bases)


def test_the_errors_tree_is_bad_input_throughout():
    import inspect

    from rvcal_ros import errors
    classes = [c for _, c in inspect.getmembers(errors, inspect.isclass)
               if c.__module__ == errors.__name__]
    assert all(issubclass(c, errors.RvcalError) for c in classes)
    assert not issubclass(errors.SimulationError, ValueError)    # the rule, kept
    assert len(classes) <= 22             # a small tree: a new class needs a catcher


def test_one_rpy_in_two_units():
    import math

    import numpy as np

    from rvcal_ros import geometry as G
    rng = np.random.default_rng(3)
    for rpy_deg in rng.uniform([-180, -89, -180], [180, 89, 180], size=(50, 3)):
        R = G.rpy_deg_to_matrix(*rpy_deg)
        assert np.array_equal(R, G.rpy_rad_to_matrix(*(math.radians(a) for a in rpy_deg)))
        assert np.allclose(G.matrix_to_rpy_deg(R), rpy_deg, atol=1e-9)
        assert np.allclose(np.degrees(G.matrix_to_rpy_rad(R)), rpy_deg, atol=1e-9)
        v = G.matrix_to_rotvec(R[None])[0]
        assert math.isclose(np.linalg.norm(v), math.acos((np.trace(R) - 1) / 2), abs_tol=1e-7)


def test_no_node_class_over_300_lines():
    """The nodes wire ROS to ROS-free objects (issue 19): no class there grows past 300."""
    import ast
    long = {}
    for f in sorted((ROOT / 'nodes').glob('*.py')):
        for node in ast.parse(f.read_text(encoding='utf-8')).body:
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > 300:
                long[f'{f.name}:{node.name}'] = node.end_lineno - node.lineno + 1
    assert long == {}
