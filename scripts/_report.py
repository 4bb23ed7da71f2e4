"""Shared by the campaign scripts: count the constraints episodes left K by, and write the tables."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path

import numpy as np

from viable_marine_env.viability import CONSTRAINT_NAMES


def first_violated_counts(first_violated: np.ndarray) -> dict[str, int]:
    """``{constraint name: episodes that left K by it}`` from :attr:`EpisodeResults.first_violated`."""
    counts = np.bincount(first_violated[first_violated >= 0], minlength=len(CONSTRAINT_NAMES))
    return {CONSTRAINT_NAMES[j]: int(counts[j]) for j in range(len(CONSTRAINT_NAMES)) if counts[j]}


def first_violated_text(counts: dict[str, int]) -> str:
    return ", ".join(f"{name.split('_')[0]}: {n}" for name, n in counts.items()) or "-"


def write_report(out: Path, script: str, header: list[str], lines: list[str], notes: str, data: dict,
                 argv=None) -> str:
    """``table.md`` (with the exact command) and ``table.json`` in ``out``; returns the Markdown."""
    command = f"python -m scripts.{script} " + " ".join(sys.argv[1:] if argv is None else argv)
    text = "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *lines, "",
                      f"Command: `{command.strip()}` ({data['wall_seconds'] / 60:.1f} min on this machine). {notes}"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(text + "\n")
    (out / "table.json").write_text(json.dumps(data, indent=2))
    return text


@contextlib.contextmanager
def quiet_c_stdout():
    """Silence the process's stdout (file descriptor 1, where C libraries print: OSQP's "Polishing not
    needed" whatever its verbose flag) for the block."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)
