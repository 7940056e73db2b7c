"""The architecture's layering (docs/design.md, module boundaries), checked by importing.

The towers (``onboard``, ``coordinator``, ``plant_sim``, ``hw_config``) and the
shared ``pmpc`` package never import the app layer ``pmpc_app`` (the CLI, the
demo, the benchmarks): a robot or a coordinator host runs its tower alone.
``plant_sim`` speaks only the serial protocol, so it imports neither the
robot's nor the coordinator's code.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

_WALK = """
import importlib, pkgutil, sys
pkg = importlib.import_module({pkg!r})
for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
    if info.name.endswith("__main__"):
        continue
    importlib.import_module(info.name)
bad = sorted(m for m in sys.modules if m.split(".")[0] in {forbidden!r})
print(bad)
sys.exit(1 if bad else 0)
"""


@pytest.mark.parametrize("pkg, forbidden", [
    ("pmpc", {"pmpc_app", "onboard", "coordinator", "plant_sim"}),
    ("onboard", {"pmpc_app", "coordinator", "plant_sim"}),
    ("coordinator", {"pmpc_app", "onboard", "plant_sim"}),
    ("plant_sim", {"pmpc_app", "onboard", "coordinator"}),
    ("hw_config", {"pmpc_app", "onboard", "coordinator", "plant_sim"}),
])
def test_a_layer_imports_nothing_above_or_beside_it(pkg, forbidden):
    proc = subprocess.run([sys.executable, "-c", _WALK.format(pkg=pkg, forbidden=sorted(forbidden))],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
