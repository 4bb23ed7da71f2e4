"""rl-baselines3-zoo as a client: ``python -m rl_zoo3.train --algo ppo --env ViableMarine-v0 --gym-packages
viable_marine_env`` trains with the hyperparameters shipped in ``agents/configs/<algo>.yml``.

The zoo reads its own ``hyperparams/<algo>.yml``, which has no entry for our env. When
``viable_marine_env`` is imported by the zoo (``--gym-packages``), :func:`install` makes the zoo
fall back to our file for ``ViableMarine-v0`` when the file it was given has no entry for it (an
explicit ``--conf-file`` with an entry still wins). Nothing else of the zoo is touched.
"""

from __future__ import annotations

from pathlib import Path

import yaml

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
