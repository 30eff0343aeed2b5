"""Wrappers of FJM-v0 and FJMResidual-v0 for rendering by simulated time."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.wrappers import RecordVideo

from fjm_gym._extras import require
from fjm_gym.rendering import FrameSchedule

__all__ = ["SimTimeRecordVideo"]


class SimTimeRecordVideo(RecordVideo):
    """Gymnasium's :class:`~gymnasium.wrappers.RecordVideo`, recording one frame per ``1/fps`` s of
    *simulated* time, so that a 10 s episode becomes a 10 s video.

    FJM-v0 steps at 10 kHz and FJMResidual-v0 at 1 kHz, but ``RecordVideo`` records a frame at
    every step: one 10 s FJM-v0 episode would be 100 000 frames (about 48 GB of RAM, a 56-minute
    video at 30 fps). This wrapper records the reset's frame and then only the steps that reach
    the next multiple of ``1/fps`` s of simulated time (:class:`fjm_gym.rendering.FrameSchedule`):
    an episode of ``T`` s from ``t = 0`` records ``floor(T·fps) + 1`` frames (``t = 0`` to ``T``),
    written at ``fps`` frames per second: a video of ``T`` s (moviepy's writer rounds the clip's
    duration and may leave out the last frame). Everything else is ``RecordVideo``'s: ``episode_trigger``,
    ``step_trigger`` (counted in env steps), ``video_length`` (counted in frames), file names.
    A recording started in the middle of an episode begins with the frame of that step.

    Example::

        import gymnasium as gym
        from fjm_gym.wrappers import SimTimeRecordVideo

        env = SimTimeRecordVideo(gym.make("fjm_gym:FJM-v0", render_mode="rgb_array"), "videos")
        env.reset(seed=0)
        ...  # step to the end of the episode: videos/rl-video-episode-0.mp4 lasts 10 s
        env.close()

    The env itself is not changed: ``env.render()`` still returns the current frame at any step
    (Gymnasium's ``rgb_array`` contract). A ``"human"`` window needs no wrapper: with
    ``render_mode="human"`` both envs draw one frame per ``1/render_fps`` s of simulated time and
    pace the window in real time.

    Needs the ``video`` extra (moviepy and pygame): ``pip install -e ".[video]"`` in the clone.

    :param env: an env with ``render_mode="rgb_array"`` whose unwrapped env has ``time``, the
        simulated time in seconds (FJM-v0, FJMResidual-v0 and FJMResidualTrain-v0 have it).
    :param video_folder: where the videos are written.
    :param fps: frames per second of simulated time, and of the video; default the env's
        ``metadata["render_fps"]`` (30).
    :param kwargs: the other keywords of :class:`gymnasium.wrappers.RecordVideo`
        (``episode_trigger``, ``step_trigger``, ``video_length``, ``name_prefix``, ...).
    :raises TypeError: for an env without a simulated ``time``.
    """

    def __init__(self, env: gym.Env, video_folder: str, fps: float | None = None, **kwargs: Any) -> None:
        require("video", "moviepy")  # RecordVideo needs it too, but names Gymnasium's extra
        if not isinstance(getattr(env.unwrapped, "time", None), (int, float)):
            raise TypeError(f"SimTimeRecordVideo needs an env whose unwrapped env has `time` (simulated seconds), as "
                            f"FJM-v0 and FJMResidual-v0 do; got {type(env.unwrapped).__name__}")
        super().__init__(env, video_folder, fps=fps, **kwargs)
        self.schedule = FrameSchedule(self.frames_per_sec)

    def start_recording(self, video_name: str) -> None:
        """Start a recording; its first capture is always a frame."""
        super().start_recording(video_name)
        self.schedule.restart()

    def _capture_frame(self) -> None:
        # RecordVideo calls this after the reset and after every step while recording.
        if self.schedule.due(self.env.unwrapped.time):
            super()._capture_frame()
