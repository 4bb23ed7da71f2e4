"""rl-baselines3-zoo as a client: ``python -m rl_zoo3.train --algo ppo --env ViableMarine-v0 --gym-packages
agents.zoo`` trains with the hyperparameters shipped in ``agents/configs/<algo>.yml``.

The zoo imports the modules named by ``--gym-packages``: this one registers the env (``import
viable_marine_env``) and, as the zoo's own ``hyperparams/<algo>.yml`` has no entry for our env, makes the
zoo fall back to our file for ``ViableMarine-v0`` when the file it was given has no entry for it (an
explicit ``--conf-file`` with an entry still wins; ``--conf-file agents/configs/ppo.yml`` works without
this module). Nothing else of the zoo is touched; the env package knows nothing of the zoo.
"""

from __future__ import annotations

from pathlib import Path

import sys

import yaml

import viable_marine_env  # noqa: F401  (registers ViableMarine-v0)

ENV_ID = "ViableMarine-v0"
CONFIG_DIR = Path(__file__).parent / "configs"


def install() -> None:
    """Teach rl_zoo3's ExperimentManager where the shipped hyperparameters of ViableMarine-v0 are."""
    from rl_zoo3.exp_manager import ExperimentManager

    if getattr(ExperimentManager, "_viable_marine_hyperparameters", False):
        return
    original = ExperimentManager.read_hyperparameters

    def read_hyperparameters(self):
        if self.env_name.gym_id == ENV_ID:
            try:
                table = yaml.safe_load(Path(self.config).read_text()) or {}
            except (OSError, yaml.YAMLError):
                table = {}
            if ENV_ID not in table and (CONFIG_DIR / f"{self.algo}.yml").is_file():
                self.config = str(CONFIG_DIR / f"{self.algo}.yml")
        return original(self)

    ExperimentManager.read_hyperparameters = read_hyperparameters
    ExperimentManager._viable_marine_hyperparameters = True


if "rl_zoo3.exp_manager" in sys.modules:  # imported by the zoo's --gym-packages
    install()
