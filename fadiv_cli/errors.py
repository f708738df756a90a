"""Errors a user can cause. The CLI turns each into one line `Error: ...` and exit code 1.

Every message says what is wrong, in which file, and what to do about it.
"""

from __future__ import annotations


class FadivError(Exception):
    """Base class of every error a user can trigger. `exit_code` is what the CLI exits with."""

    exit_code = 1


class BadOptionError(FadivError):
    """A command-line option (or a combination of options) that cannot work. Exit code 2."""

    exit_code = 2


class SceneError(FadivError):
    """A scene folder or pose file that cannot be read or does not make sense."""


class DepthRangeError(SceneError):
    """A depth range that is not two numbers with 0 < near < far < inf (`fadiv_cli.depth_range.DepthRange`).

    Exit code 1 for a range read from a scene or benchmark file, 2 for one given as --near/--far.
    """

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code


class ImageError(SceneError):
    """An input image that is missing, corrupt or unusable."""


class TrajectoryError(FadivError):
    """A trajectory file or name that cannot be turned into camera poses."""


class ModelError(FadivError):
    """An unknown variant, or a model that cannot run on the given input."""


class CheckpointError(FadivError):
    """A checkpoint that is missing, corrupt, or does not match the asked variant."""


class OutputError(FadivError):
    """An output path that cannot be written, or that exists without --overwrite."""


class ResourceError(FadivError):
    """Not enough memory for the job, or a missing external tool (ffmpeg)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be so that a render stops the same way (whole frames kept,
    a video finalised); the CLI exits 143 (128 + SIGTERM) instead of 130."""

    exit_code = 143
