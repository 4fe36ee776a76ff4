"""`oxe`: the command line. One verb per job; heavy libraries load only when a verb needs them."""

from __future__ import annotations

import logging
import os
import sys

import click

from oxe_pipeline.app import cli_data, cli_export, cli_mix, cli_qa, cli_train
from oxe_pipeline.core import host_memory
from oxe_pipeline.core.errors import OxeError

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")


def _quiet_libraries() -> None:
    logging.getLogger().setLevel(logging.ERROR)
    for name in ("absl", "apache_beam", "tensorflow", "jax", "orbax"):
        logging.getLogger(name).setLevel(logging.ERROR)
    # Beam logs a failing DoFn's exception with its traceback before re-raising it; the
    # conversion's own errors are then reported once, as one line, by _OxeGroup
    logging.getLogger("apache_beam.runners.common").setLevel(logging.CRITICAL)
    try:
        import absl.logging

        absl.logging.set_verbosity(absl.logging.ERROR)
    except ImportError:
        pass


class _OxeGroup(click.Group):
    """Turns the project's errors into one clear line on stderr and exit code 2."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except OxeError as exc:
            click.secho(f"error: {exc}", fg="red", err=True)
            sys.exit(exc.exit_code)


@click.group(cls=_OxeGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="oxe-pipeline")
def main() -> None:
    """Curate Open X-Embodiment robot datasets: convert, inspect, mix, train."""
    _quiet_libraries()


for command in (
    cli_data.convert,
    cli_data.publish,
    cli_data.inspect,
    cli_qa.qa_command,
    cli_data.datasets,
    cli_export.export,
    cli_mix.mix,
    cli_train.train,
    cli_data.generate,
    cli_train.demo,
):
    main.add_command(command)


# verbs that run JAX: restarted once under an allocator that does not page-fault XLA's buffers
JAX_VERBS = (("train",), ("demo",), ("mix", "learn"))


def entry() -> None:
    """The ``oxe`` console script: ``main``, after restarting a JAX verb under the fast host
    allocator (``core.host_memory``; ``OXE_ALLOCATOR=system`` keeps the system one)."""
    words = tuple(a for a in sys.argv[1:3] if not a.startswith("-"))
    if any(words[: len(v)] == v for v in JAX_VERBS):
        try:
            host_memory.reexec_with_fast_allocator()
        except ValueError as exc:
            click.secho(f"error: {exc}", fg="red", err=True)
            sys.exit(2)
    main()


if __name__ == "__main__":
    entry()
