"""Options and helpers shared by the commands that render (render, eval, batch)."""

from __future__ import annotations

import functools

import click

from fadiv_cli.models.registry import DEFAULT_RENDERER as DEFAULT_MODEL  # a leaf: no torch, --help stays fast


class FiniteFloatRange(click.FloatRange):
    """click.FloatRange that also refuses nan and inf (every comparison with nan is false, so a range
    alone lets it through)."""

    def convert(self, value, param, ctx):
        import math

        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{rv} is not a finite number: give a number{self._range_hint()}", param, ctx)
        return rv

    def _range_hint(self) -> str:
        return f" in the range {self._describe_range()}" if self.min is not None or self.max is not None else ""


def current_model_name(name: str | None) -> str | None:
    """The current name of a renderer; a former name is accepted with a one-line note on stderr."""
    if name is None:
        return None
    from fadiv_cli.models.registry import resolve_alias

    new, note = resolve_alias(name)
    if note:
        click.echo(f"Note: {note}", err=True)
    return new


def _model_option_callback(ctx, param, value):
    return current_model_name(value)


PRECISIONS = ("auto", "fp32", "bf16", "fp16")
PRECISION_HELP = "Network precision (auto: bf16 on CPUs that do it fast, fp16 on CUDA)."
DEVICE_HELP = "torch device, e.g. cpu or cuda."
VIEWS_HELP = "Input views by name or 0-based index."


def _apply(f, opts):
    for opt in reversed(opts):
        f = opt(f)
    return f


def _precision_option(default="auto", help=PRECISION_HELP):
    return click.option("--precision", type=click.Choice(PRECISIONS), default=default,
                        show_default=default is not None, help=help)


def fps_option_callback(ctx, param, value):
    """--fps checked once, before any work (`fadiv_cli.writers.check_fps`: nan and inf refused too)."""
    if value is None:
        return None
    from fadiv_cli.writers import check_fps

    return check_fps(value, "--fps")


def device_option_callback(ctx, param, value):
    """--device checked once, before any work (`fadiv_cli.runtime.check_device`)."""
    from fadiv_cli.runtime import check_device

    return check_device(value)


def _device_option(default="cpu", help=DEVICE_HELP, devices=None):
    return click.option("--device", type=click.Choice(devices) if devices else None, default=default,
                        show_default=default is not None, help=help, callback=device_option_callback)


def precision_device_options(f=None, *, precision_default="auto", precision_help=PRECISION_HELP, devices=None,
                             device_default="cpu", device_help=DEVICE_HELP):
    """--precision (auto, fp32, bf16, fp16) and --device; train gives its own defaults (None: from
    its config) and the devices it knows."""

    def deco(fn):
        return _apply(fn, [_precision_option(precision_default, precision_help),
                           _device_option(device_default, device_help, devices)])

    return deco(f) if f is not None else deco


def depth_range_options(f):
    """--near and --far: the plane range in scene units, both or neither. The command gets them as
    one value, `depth_range` (`fadiv_cli.depth_range.DepthRange`, or None), checked before its body runs."""

    @functools.wraps(f)
    def with_range(*args, near=None, far=None, **kwargs):
        from fadiv_cli.depth_range import DepthRange

        return f(*args, depth_range=DepthRange.from_options(near, far), **kwargs)

    return _apply(with_range, [
        click.option("--near", type=float, default=None, help="Nearest plane depth in scene units (with --far)."),
        click.option("--far", type=float, default=None, help="Farthest plane depth in scene units (with --near)."),
    ])


def views_option(*names, dest: str = "views", help: str = VIEWS_HELP):
    """The input-view option (`fadiv_cli.scenes.input_views`), by default --views: A,B[,C] of view
    names or 0-based indices."""
    return click.option(*(names or ("--views",)), dest, default=None, metavar="A,B[,C]", help=help)


def model_options(f):
    """--model, --checkpoint, --allow-untrained, --precision, --mixed-scale, --device."""
    return _apply(f, [
        click.option("-m", "--model", "model_name", default=None, metavar="NAME", callback=_model_option_callback,
                     help=f"Model variant (see `fadiv models`), or 'classic'. Default: {DEFAULT_MODEL}."),
        click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
                     help="Load weights from this fadiv checkpoint (its stored config rebuilds the model)."),
        click.option("--allow-untrained", is_flag=True,
                     help="Run a learned variant with random weights when it has none (for testing)."),
        _precision_option(),
        click.option("--mixed-scale", is_flag=True,
                     help="Soft masks at half resolution, fusion at full (soft-mask variants only)."),
        _device_option(),
    ])


def load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device):
    """Resolve the model options into a model (library errors pass through to the CLI boundary)."""
    from pathlib import Path

    from fadiv_cli.models import get_model

    name = model_name or (None if checkpoint else DEFAULT_MODEL)
    return get_model(
        name,
        checkpoint=Path(checkpoint) if checkpoint else None,
        allow_untrained=allow_untrained,
        precision=precision,
        device=device,
        mixed_scale=mixed_scale,
    )


def variant_facts(model_name, checkpoint):
    """(num_views, has_masks) known before loading any weights, or (None, None) with only a
    checkpoint. num_views is None for a renderer that takes any number of views."""
    name = model_name or (None if checkpoint else DEFAULT_MODEL)
    if name is None:
        return None, None
    from fadiv_cli.models.registry import get_renderer_spec

    spec = get_renderer_spec(name)
    return spec.num_views, spec.has_masks


def parse_views_count(spec: str | None) -> int | None:
    return None if spec is None else len([s for s in spec.split(",") if s.strip()])


def stderr_console():
    from rich.console import Console

    return Console(stderr=True)


def stop_on_signals(ask=None) -> None:
    """Ctrl-C and `kill -INT` raise KeyboardInterrupt, SIGTERM raises `Terminated` (a KeyboardInterrupt):
    a render stops as after Ctrl-C. SIGINT is reset to Python's handler because a shell that starts a
    command in the background (`fadiv render ... &` in a script) makes it ignore SIGINT.

    With `ask` (e.g. `fadiv_cli.train.request_stop`) the signals raise nothing: `ask("interrupted")`
    or `ask("terminated")` is called and the job stops where it can."""
    import signal
    import threading

    from fadiv_cli.errors import Terminated

    if threading.current_thread() is not threading.main_thread():
        return

    def _term(signum, frame):
        raise Terminated()

    if ask is not None:
        signal.signal(signal.SIGINT, lambda signum, frame: ask("interrupted"))
        signal.signal(signal.SIGTERM, lambda signum, frame: ask("terminated"))
    else:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _term)
    ignore_file_size_signal()


def ignore_file_size_signal() -> None:
    """A write past the file size limit (ulimit -f) fails with EFBIG, said as such, instead of
    SIGXFSZ killing the process with its partial video (ffmpeg inherits the setting)."""
    import signal

    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
