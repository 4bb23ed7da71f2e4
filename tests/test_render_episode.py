"""scripts/render_episode: the README's picture is an episode the env renders itself."""

from __future__ import annotations

import builtins

import numpy as np
import pytest

pytest.importorskip("pygame")
PIL = pytest.importorskip("PIL.Image")

from scripts.render_episode import record_frames, save_gif  # noqa: E402


def test_the_fig7_episode_reaches_g_and_is_written_as_a_gif_by_either_writer(tmp_path, monkeypatch):
    frames, info = record_frames(stride=40, after=0.0)
    assert info["success"] and info["max_constraint"] <= 0.0  # ends in G, inside K
    assert len(frames) >= 3 and frames[0].ndim == 3 and frames[0].dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])  # the vehicle moved
    save_gif(frames, tmp_path / "a.gif", fps=5)
    real_import = builtins.__import__

    def no_imageio(name, *args, **kwargs):
        if name.startswith("imageio"):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_imageio)  # the matplotlib + Pillow fallback
    save_gif(frames, tmp_path / "b.gif", fps=5)
    for name in ("a.gif", "b.gif"):
        with PIL.open(tmp_path / name) as gif:
            assert gif.format == "GIF" and gif.n_frames == len(frames)


def test_bad_arguments_are_clear():
    with pytest.raises(ValueError, match="stride"):
        record_frames(stride=0)
    with pytest.raises(ValueError, match="after"):
        record_frames(after=-1.0)
