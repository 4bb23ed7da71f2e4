"""The layers import downward only: viable_marine_env <- safety_filter <- agents <- scripts.

viable_marine_env (physics, K, the task, the envs) imports nothing of safety_filter or agents and no RL
library; safety_filter imports nothing of agents; no package imports another's private modules."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["viable_marine_env", "safety_filter", "agents", "scripts"]
RL_LIBRARIES = {"stable_baselines3", "sb3_contrib", "torch", "rl_zoo3", "ray", "tensorboard"}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names += [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
    return names


@pytest.mark.parametrize("layer", LAYERS)
def test_no_module_imports_a_higher_layer_or_another_packages_private_module(layer):
    higher = LAYERS[LAYERS.index(layer) + 1:]
    for path in sorted((ROOT / layer).rglob("*.py")):
        for name in _imports(path):
            top = name.split(".")[0]
            assert top not in higher, f"{path.relative_to(ROOT)} imports {name} (a higher layer)"
            if layer == "viable_marine_env":
                assert top not in RL_LIBRARIES, f"{path.relative_to(ROOT)} imports {name} (an RL library)"
            parts = name.split(".")
            if top in LAYERS and top != layer:
                assert not any(p.startswith("_") for p in parts[1:]), \
                    f"{path.relative_to(ROOT)} imports {name}, private to {top}"


def test_the_env_and_the_filter_import_without_any_rl_library():
    code = ("import sys, gymnasium as gym, viable_marine_env, safety_filter, viable_marine_env.reachability; "
            "gym.make('ViableMarine-v0'); "
            f"print(sorted(m for m in {sorted(RL_LIBRARIES)!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"
