"""The `fadiv` command line: a thin click + rich boundary over the library.

This package is the only place that prints, exits, or reads the environment (all of it in `env.py`). Each command lives in
its own module, imported and registered below by name (a broken command module fails loudly); heavy
imports (torch, cv2) happen inside command bodies so that `fadiv --help` is instant. Library errors
(`FadivError`) become one line `Error: ...` on stderr and the error's exit code (1, or 2 for bad
options); a traceback appears only for real bugs, with locals when FADIV_DEBUG=1.
"""

from __future__ import annotations

import errno

import click

from fadiv_cli import __version__
from fadiv_cli.cli import env
from fadiv_cli.cli.batch import batch_cmd
from fadiv_cli.cli.bench import bench_group
from fadiv_cli.cli.eval_cmd import eval_cmd
from fadiv_cli.cli.export_cmd import export_cmd
from fadiv_cli.cli.models_cmd import models_cmd
from fadiv_cli.cli.poses_cmd import poses_cmd
from fadiv_cli.cli.preview_cmd import preview_cmd
from fadiv_cli.cli.render import render_cmd
from fadiv_cli.cli.synth import synth
from fadiv_cli.cli.train import train_cmd
from fadiv_cli.cli.triplets_cmd import triplets_cmd
from fadiv_cli.cli.views_cmd import views_cmd


class FadivGroup(click.Group):
    """Click group that turns library errors into `Error: ...` lines at one boundary."""

    def invoke(self, ctx):
        from fadiv_cli.errors import FadivError

        try:
            return super().invoke(ctx)
        except FadivError as e:
            click.echo(f"Error: {e}", err=True)
            ctx.exit(e.exit_code)
        except KeyboardInterrupt as e:
            code = getattr(e, "exit_code", 130)
            click.echo("Terminated." if code == 143 else "Interrupted.", err=True)
            ctx.exit(code)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except OSError as e:
            if e.errno != errno.ENAMETOOLONG:  # the system cannot even look a given path up
                raise
            from fadiv_cli.textio import shorten

            click.echo(f"Error: the path {shorten(str(e.filename), 120)} is longer than the file system allows "
                       f"({e.strerror}): give a shorter path", err=True)
            ctx.exit(1)
        except Exception:
            if env.debug():
                from rich.console import Console

                Console(stderr=True).print_exception(show_locals=True)
                ctx.exit(3)
            raise


@click.group(cls=FadivGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="fadiv")
def cli():
    """fadiv: fly-through videos from two or three posed photos (FaDIV-Syn view synthesis)."""
    if not env.keep_allocator():
        from fadiv_cli.runtime import keep_freed_memory

        keep_freed_memory()  # large tensors reused instead of re-mapped every frame (see runtime.py)
    ffmpeg = env.ffmpeg()
    if ffmpeg is not None:  # for this command only (a test's next command may run without it)
        from fadiv_cli import writers

        writers.use_ffmpeg(ffmpeg)
        click.get_current_context().call_on_close(lambda: writers.use_ffmpeg(None))


for _command in (render_cmd, models_cmd, eval_cmd, bench_group, train_cmd, synth, batch_cmd, preview_cmd,
                 views_cmd, export_cmd, triplets_cmd, poses_cmd):
    cli.add_command(_command)


def main() -> None:
    cli(prog_name="fadiv")


if __name__ == "__main__":
    main()
