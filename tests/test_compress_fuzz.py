"""10^4 random mutations (byte flips, truncation, extension, overwrites, header field edits) of a small
.btfz and a small .btf through our readers and the BTF API: only clean BtfrigErrors or good data.

Each run is a child process with a 3 GiB address-space limit: a reader that tries a huge allocation
(a header claiming 10^12 texels) fails with MemoryError there, which counts as a failure here.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
N = 10_000


@pytest.mark.parametrize("kind", ["btfz", "btf"])
def test_mutated_files_give_clean_errors_or_good_data(kind):
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(HERE.parent), str(HERE)])}
    r = subprocess.run([sys.executable, str(HERE / "fuzz_readers.py"), kind, str(N), "15"], env=env,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["n_failures"] == 0, res["failures"]
    assert res["refused"] + res["read"] == N
    assert res["refused"] > N // 10 and res["read"] > 10, res  # both outcomes are exercised


def test_the_memory_bound_of_the_fuzz_child_holds():
    code = ("import resource, numpy as np; resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))\n"
            "try:\n    np.ones(2**32, np.uint8)\nexcept MemoryError:\n    print('bounded')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "bounded", r.stderr[-500:]
