"""docs/cli.md, the command-line reference, generated from the click commands themselves.

Every command of the ``oxe`` group with its usage, help, arguments and options (type, default,
help) as Markdown. ``make docs`` writes it (``python -m oxe_pipeline.app.cli_doc``); a test
fails when the committed file differs from what the commands generate, so a flag renamed in
code without ``make docs`` cannot leave the reference behind.
"""

from __future__ import annotations

import inspect

import click

from oxe_pipeline.app.cli import main

HEADER = """# `oxe` command reference

Generated from the click commands by `make docs` (`python -m oxe_pipeline.app.cli_doc`); do not
edit by hand. Every command also takes `-h` / `--help`. The guides ([README](../README.md)) show
the commands in use.
"""


def walk(group: click.Group, ctx: click.Context) -> list[tuple[click.Command, click.Context]]:
    """Every command under ``group`` (groups included, depth first, sorted by name), each with
    its own context (``ctx.command_path`` is e.g. ``"oxe mix build"``)."""
    out = []
    for name in sorted(group.commands):
        command = group.commands[name]
        if command.hidden:
            continue
        sub = click.Context(command, info_name=name, parent=ctx)
        out.append((command, sub))
        if isinstance(command, click.Group):
            out += walk(command, sub)
    return out


def _paragraphs(text: str | None) -> str:
    """A docstring as Markdown paragraphs: its hard-wrapped lines joined, blank lines kept."""
    text = inspect.cleandoc(text or "").split("\f")[0]
    paras = [" ".join(p.split()) for p in text.replace("\b\n", "").split("\n\n")]
    return "\n\n".join(p for p in paras if p)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _default(param: click.Parameter, ctx: click.Context) -> str:
    """What an option defaults to, as shown in the table ("" when nothing is set)."""
    if isinstance(param, click.Option) and isinstance(param.show_default, str):
        return param.show_default
    value = param.get_default(ctx, call=False)
    if callable(value):
        return "(computed)"
    if value is None or value is False or value == () or not _is_set(value):
        return ""
    return f"`{value}`"


def _is_set(value) -> bool:
    """click marks "no default" with a sentinel (``UNSET``) in recent versions, None in older."""
    return type(value).__name__ != "Sentinel"


def _option_row(option: click.Option, ctx: click.Context) -> str:
    names = ", ".join(f"`{n}`" for n in (*option.opts, *option.secondary_opts))
    kind = "flag" if option.is_flag else _cell(option.make_metavar(ctx))
    extra = option.get_help_extra(ctx)
    notes = [extra[k] for k in ("range",) if k in extra]
    if option.required:
        notes.append("required")
    if option.multiple:
        notes.append("repeatable")
    if option.envvar:
        envvars = [option.envvar] if isinstance(option.envvar, str) else option.envvar
        notes.append("env " + ", ".join(f"`{e}`" for e in envvars))
    kind += f" ({'; '.join(notes)})" if notes else ""
    return f"| {names} | {kind} | {_default(option, ctx)} | {_cell(_paragraphs(option.help))} |"


def command_section(command: click.Command, ctx: click.Context) -> str:
    """One command's section: heading, usage, help, its arguments and options, and for a group
    links to its commands."""
    usage = " ".join([ctx.command_path, *command.collect_usage_pieces(ctx)])
    lines = [f"## `{ctx.command_path}`", "", "```", usage, "```", "", _paragraphs(command.help), ""]
    arguments = [p for p in command.params if isinstance(p, click.Argument)]
    options = [p for p in command.params if isinstance(p, click.Option) and not p.hidden]
    if arguments:
        lines += ["Arguments: " + ", ".join(f"`{a.make_metavar(ctx)}`" for a in arguments), ""]
    if options:
        lines += ["| option | type | default | help |", "|---|---|---|---|"]
        lines += [_option_row(o, ctx) for o in options]
        lines.append("")
    if command.context_settings.get("ignore_unknown_options"):
        lines += ["Options it does not know pass through (see its help).", ""]
    if isinstance(command, click.Group):
        names = sorted(n for n, c in command.commands.items() if not c.hidden)
        lines += [f"- [`{ctx.command_path} {n}`](#{_anchor(ctx, n)})" for n in names]
        lines.append("")
    return "\n".join(lines)


def _anchor(ctx: click.Context, name: str) -> str:
    """The GitHub anchor of a subcommand's heading: "`oxe mix build`" -> "oxe-mix-build"."""
    return f"{ctx.command_path} {name}".replace(" ", "-")


def markdown(group: click.Group, name: str = "oxe") -> str:
    """The whole reference for ``group`` (the ``oxe`` CLI): a header, then one section per
    command, the group itself first."""
    root = click.Context(group, info_name=name)
    sections = [command_section(cmd, c) for cmd, c in [(group, root), *walk(group, root)]]
    return "\n".join([HEADER, *sections]).rstrip("\n") + "\n"


if __name__ == "__main__":  # `make docs`: python -m oxe_pipeline.app.cli_doc > docs/cli.md
    click.echo(markdown(main), nl=False)
