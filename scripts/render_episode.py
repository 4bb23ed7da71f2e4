"""Render one episode with the env's own renderer and save it as a GIF (the README's picture).

The paper's Fig. 7 scenario (start with c2 = c4 = 0, on the edge of K) under the paper's switching law
(26), :class:`agents.analytic.SwitchingController`, at the env's default ``dt = 0.05 s``. Every
``--stride``-th frame of ``env.render()`` (``render_mode="rgb_array"``) is kept, from the start until
``--after`` seconds past the first entry into the goal set G (or the end of the episode), downscaled
to ``--size`` pixels.

    python -m scripts.render_episode --out docs/figures/episode.gif     # about 15 s

Writes with imageio if it is installed, else with matplotlib's Pillow writer (Pillow comes with
matplotlib).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

import viable_marine_env  # noqa: F401  (registers ViableMarine-v0)
from agents.analytic import SwitchingController


def record_frames(scenario: str = "paper_fig7", dt: float = 0.05, stride: int = 4, after: float = 3.0,
                  seed: int = 0) -> tuple[list[np.ndarray], dict]:
    """Run one episode and return the kept frames and the last step's ``info``.

    :param scenario: a scenario of :mod:`viable_marine_env.scenarios`
    :param dt: control period [s]
    :param stride: keep every ``stride``-th step's frame
    :param after: stop this many seconds after the first entry into G
    :param seed: the reset seed
    """
    if stride < 1:
        raise ValueError(f"stride={stride!r} is not allowed: stride must be an integer >= 1")
    if not after >= 0:
        raise ValueError(f"after={after!r} is not allowed: after must be >= 0 s")
    env = gym.make("ViableMarine-v0", scenario=scenario, dt=dt, render_mode="rgb_array")
    ctrl = SwitchingController.from_env(env)
    obs, info = env.reset(seed=seed)
    frames = [env.render()]
    t_goal, step = math.inf, 0
    while True:
        action, _ = ctrl.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        step += 1
        if info["success"] and t_goal == math.inf:
            t_goal = info["time"]
        done = terminated or truncated or info["time"] >= t_goal + after
        if step % stride == 0 or done:
            frames.append(env.render())
        if done:
            break
    env.close()
    return frames, info


def _downscale(frame: np.ndarray, size: int) -> np.ndarray:
    from PIL import Image  # Pillow comes with matplotlib

    return np.asarray(Image.fromarray(frame).resize((size, size), Image.LANCZOS))


def save_gif(frames: list[np.ndarray], path: Path, fps: float) -> None:
    """Write ``frames`` (H, W, 3) uint8 to ``path`` as a looping GIF at ``fps`` frames per second."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import imageio.v2 as imageio
    except ImportError:
        imageio = None
    if imageio is not None:
        imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    h, w = frames[0].shape[:2]
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.axis("off")
    image = ax.imshow(frames[0])
    anim = FuncAnimation(fig, lambda k: (image.set_data(frames[k]),), frames=len(frames))
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures/episode.gif"))
    parser.add_argument("--scenario", default="paper_fig7")
    parser.add_argument("--stride", type=int, default=4, help="keep every stride-th step's frame")
    parser.add_argument("--after", type=float, default=3.0, help="seconds to show after entering G")
    parser.add_argument("--size", type=int, default=320, help="width and height of the GIF [px]")
    parser.add_argument("--speed", type=float, default=2.0, help="playback speed relative to real time")
    args = parser.parse_args(argv)
    dt = 0.05
    frames, info = record_frames(args.scenario, dt=dt, stride=args.stride, after=args.after)
    frames = [_downscale(f, args.size) for f in frames]
    save_gif(frames, args.out, fps=args.speed / (args.stride * dt))
    size = args.out.stat().st_size / 1e6
    print(f"{args.out}: {len(frames)} frames, {size:.2f} MB; episode ended at t = {info['time']:.2f} s, "
          f"in G: {info['success']}, max_j c_j at the end: {info['max_constraint']:+.4f}")


if __name__ == "__main__":
    main()
