"""The package imports and its compiled core is the one built from this tree."""

import pykin_grasp
from pykin_grasp import _core


def test_compiled_core_version_matches_package():
    assert _core.__version__ == pykin_grasp.__version__


def test_the_command_line_runs_one_torch_thread_unless_told_otherwise():
    import os
    import subprocess
    import sys

    code = "from pykin_grasp import cli; cli._torch_threads(); import torch; print(torch.get_num_threads())"

    def threads(**env):
        base = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "PYKIN_GRASP_THREADS")}
        return subprocess.run([sys.executable, "-c", code], env=base | env, capture_output=True, text=True, check=True).stdout.strip()

    assert threads() == "1"
    assert threads(PYKIN_GRASP_THREADS="2") == "2"
    assert threads(OMP_NUM_THREADS="2") == "2"  # the user's own OpenMP setting is kept
    failed = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYKIN_GRASP_THREADS": "0"}, capture_output=True, text=True)
    assert failed.returncode != 0 and "positive integer" in failed.stderr
