"""The advice's sampler keeps its freed memory: the cold path's page faults (issue 20)."""
import subprocess
import sys

import pytest

SCRIPT = r'''
import hashlib, resource, sys
import numpy as np
import rvcal_ros.planning.reachable as R
from rvcal_ros.model import load_model
if sys.argv[1] == 'default':
    R.keep_freed_memory = lambda: None          # glibc's default: the heap trimmed
m = load_model('config/rv3aj_paper.yaml')
P = np.array([[417.0 + 10 * k, 0.0, 30.0] for k in range(30)])
L = np.full(len(P), m.bar_of(0))
R._sample_placements(m, P, L, 100, np.random.default_rng(0), 100, 5, m.vector)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
out = R._sample_placements(m, P, L, 100, np.random.default_rng(0), 100, 5, m.vector)
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
h = hashlib.sha256(b''.join(np.ascontiguousarray(x).tobytes() for x in out)).hexdigest()
print(faults, h)
'''


def _run(mode):
    p = subprocess.run([sys.executable, '-c', SCRIPT, mode], capture_output=True,
                       text=True, check=True)
    faults, digest = p.stdout.split()
    return int(faults), digest


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='glibc heap tuning')
def test_a_second_sampling_faults_no_page_in_and_samples_the_same():
    faults, digest = _run('kept')
    faults_default, digest_default = _run('default')
    assert digest == digest_default             # the same samples, bit for bit
    # pages faulted in again per sampling with the heap trimmed (1,700 to 10,000 seen,
    # with the machine's memory state); kept: the pages are reused
    assert faults < 500
    assert faults_default > 3 * faults + 1000, (faults, faults_default)
