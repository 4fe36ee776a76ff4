"""The documentation cannot drift: links resolve, every command it shows exists, docs/cli.md is
what the click commands generate.

README.md and docs/*.md are checked: every relative link names a file that exists (and, with
``#anchor``, a heading of it); every ``oxe VERB [SUBVERB] --flag`` in a shell code block or in
inline code names a real command and real options of it (looked up in click's own command
objects, never in help text); every ``make TARGET`` is a target of the Makefile. The checker is
a few pure functions over a document's text, tested here on snippets that name a flag the CLI
lacks and against a command whose option was renamed.
"""

from __future__ import annotations

import functools
import glob
import os
import re
import shlex

import click

from oxe_pipeline.app import cli, cli_doc
from oxe_pipeline.core import paths

FENCE = re.compile(r"^(```|~~~)\s*([\w+-]*)")
SHELL = {"", "bash", "sh", "shell", "console", "text"}
INLINE = re.compile(r"(`+)(?!`)(.+?)(?<!`)\1(?!`)", re.S)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
SEPARATORS = re.compile(r"\|\||&&|[|;\n]|\$\(")


def _fenced(text: str) -> tuple[list[str], list[tuple[int, str, bool]]]:
    """A Markdown document -> (its lines with fenced code blanked, the fenced shell blocks as
    (first line, text, True))."""
    lines, blocks, block, lang, start = [], [], None, "", 0
    for n, line in enumerate(text.split("\n"), 1):
        fence = FENCE.match(line.strip())
        if block is None and fence:
            block, lang, start = [], fence.group(2).lower(), n + 1
        elif block is not None and FENCE.match(line.strip()):
            if lang in SHELL:
                blocks.append((start, "\n".join(block), True))
            block = None
        elif block is not None:
            block.append(line)
        else:
            lines.append(line)
            continue
        lines.append("")
    return lines, blocks


def split_doc(text: str) -> tuple[list[tuple[int, str, bool]], str]:
    """A Markdown document -> (shell snippets as (line, text, is a block): fenced shell blocks
    and inline code spans (one line, even when wrapped); the prose with every code block and
    span blanked out, lines kept)."""
    lines, snippets = _fenced(text)
    prose = "\n".join(lines)
    for m in INLINE.finditer(prose):
        if "\n\n" not in m.group(2):
            line = prose.count("\n", 0, m.start()) + 1
            snippets.append((line, m.group(2).replace("\n", " "), False))
    return snippets, INLINE.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)), prose)


def anchors(text: str) -> set[str]:
    """The GitHub anchors of a document's headings ("## The `oxe qa` flags" -> "the-oxe-qa-flags";
    a repeated heading gets -1, -2, ...)."""
    seen: dict[str, int] = {}
    for line in _fenced(text)[0]:
        heading = re.match(r"^#{1,6}\s+(.+?)\s*#*$", line)
        if heading:
            slug = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading.group(1)).lower()
            slug = re.sub(r"[^\w\- ]", "", slug).replace(" ", "-")
            seen[slug] = seen.get(slug, -1) + 1
            if seen[slug]:
                seen[f"{slug}-{seen[slug]}"] = 0
    return set(seen)


def link_problems(doc: str, text: str, root: str) -> list[str]:
    """Relative links of ``doc`` (a path under ``root``) whose file or heading does not exist."""
    _, prose = split_doc(text)
    problems = []
    for n, line in enumerate(prose.split("\n"), 1):
        for target in LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            file, _, anchor = target.partition("#")
            path = os.path.normpath(os.path.join(root, os.path.dirname(doc), file)) if file else ""
            where = os.path.join(root, doc) if not file else path
            if file and not os.path.exists(path):
                missing = os.path.relpath(path, root)
                problems.append(f"{doc}:{n}: link to {target}: {missing} does not exist")
            elif anchor and where.endswith(".md"):
                with open(where) as f:
                    if anchor not in anchors(f.read()):
                        problems.append(f"{doc}:{n}: link to {target}: no heading #{anchor}")
    return problems


def _words(snippet: str, block: bool) -> list[tuple[int, list[str]]]:
    """A shell snippet -> its simple commands as (line offset, words): continuations joined
    onto their first line, pipes and ``&&`` split, comments dropped in code blocks."""
    out, lines = [], snippet.split("\n")
    for offset in range(len(lines)):
        if offset and lines[offset - 1].endswith("\\"):
            continue  # read with the line it continues
        end = offset
        while lines[end].endswith("\\") and end + 1 < len(lines):
            end += 1
        for part in SEPARATORS.split(" ".join(w.rstrip("\\") for w in lines[offset : end + 1])):
            try:
                words = shlex.split(part, comments=block)
            except ValueError:
                words = part.split()
            while words and (words[0] == "$" or re.match(r"^[A-Z_][A-Z0-9_]*=", words[0])):
                words = words[1:]  # a prompt, or VAR=value before the command
            if words[1:3] == ["-m", "oxe_pipeline.app.cli"]:  # python -m oxe_pipeline.app.cli
                words = ["oxe", *words[3:]]
            if words:
                out.append((offset, words))
    return out


def _flags(words: list[str]) -> list[str]:
    """The option names among a command's words: "[--json]" -> "--json", "--out=X" -> "--out",
    "--src/--out" -> both."""
    out = []
    for word in words:
        word = word.strip("[]{}(),.:'\"")
        if re.match(r"^--?[A-Za-z]", word):
            out += [w.split("=")[0] for w in word.split("/") if w.startswith("-")]
    return out


def command_problems(text: str, group: click.Group, targets: set[str], passthrough) -> list:
    """(line, problem) for every ``oxe ...`` naming a command or option ``group`` lacks and every
    ``make TARGET`` not in ``targets``. ``passthrough(flag)`` says whether a command
    that passes unknown options on (to Beam) knows ``flag``."""
    snippets, _ = split_doc(text)
    problems = []
    for line, snippet, block in snippets:
        for offset, words in _words(snippet, block):
            name = os.path.basename(words[0])
            if name == "make":
                bad = [w for w in words[1:] if not w.startswith("-") and "=" not in w]
                bad = [f"make {w}: no such Makefile target" for w in bad if w not in targets]
            else:
                bad = _oxe_problems(words, group, passthrough) if name == "oxe" else []
            problems += [(line + offset, p) for p in bad]
    return sorted(problems)


def _oxe_problems(words: list[str], group: click.Group, passthrough) -> list[str]:
    ctx = click.Context(group, info_name="oxe")
    command, rest = group, words[1:]
    while isinstance(command, click.Group) and rest and re.match(r"^[a-z][a-z0-9_-]*$", rest[0]):
        sub = command.commands.get(rest[0])
        if sub is None:
            return [f"{ctx.command_path} {rest[0]}: no such command"]
        command, ctx, rest = sub, click.Context(sub, info_name=rest[0], parent=ctx), rest[1:]
    known = set(ctx.help_option_names)
    for param in command.params:
        known |= {*param.opts, *param.secondary_opts} if isinstance(param, click.Option) else set()
    lets_through = command.context_settings.get("ignore_unknown_options")
    return [
        f"{ctx.command_path} {flag}: no such option"
        for flag in _flags(rest)
        if flag not in known and not (lets_through and passthrough(flag))
    ]


def makefile_targets(text: str) -> set[str]:
    """The targets a Makefile defines ("demo: $(STAMP)" -> "demo"; variables are not targets)."""
    return set(re.findall(r"^([A-Za-z0-9_][\w.-]*)\s*:(?!=)", text, re.M))


@functools.lru_cache(maxsize=1)
def _beam_options() -> frozenset[str]:
    """Every pipeline option Beam's runners define (``oxe convert`` passes them through)."""
    import argparse

    import apache_beam.runners.dask.dask_runner  # noqa: F401 (registers --dask_* options)
    from apache_beam.options.pipeline_options import PipelineOptions

    parser, todo, seen = (
        argparse.ArgumentParser(conflict_handler="resolve"),
        [PipelineOptions],
        set(),
    )
    while todo:
        for sub in todo.pop().__subclasses__():
            if sub not in seen:
                seen.add(sub)
                todo.append(sub)
                sub._add_argparse_args(parser)
    return frozenset(parser._option_string_actions)


def beam_passthrough(flag: str) -> bool:
    """The verbs that pass unknown options on (``oxe convert``, ``oxe qa``) hand them to Beam:
    a flag passes when Beam defines it."""
    return flag in _beam_options()


def _docs() -> list[str]:
    docs = sorted(glob.glob(os.path.join(paths.REPO_ROOT, "docs", "*.md")))
    return ["README.md", *(os.path.relpath(d, paths.REPO_ROOT) for d in docs)]


def _read(relpath: str) -> str:
    with open(os.path.join(paths.REPO_ROOT, relpath)) as f:
        return f.read()


def test_every_relative_link_resolves():
    problems = [p for doc in _docs() for p in link_problems(doc, _read(doc), paths.REPO_ROOT)]
    assert not problems, "links to what does not exist:\n" + "\n".join(problems)


def test_every_command_shown_exists():
    targets = makefile_targets(_read("Makefile"))
    problems = [
        f"{doc}:{line}: {p}"
        for doc in _docs()
        for line, p in command_problems(_read(doc), cli.main, targets, beam_passthrough)
    ]
    assert not problems, "commands the CLI or Makefile lack:\n" + "\n".join(problems)


def test_cli_reference_is_current():
    assert _read("docs/cli.md") == cli_doc.markdown(cli.main), (
        "docs/cli.md is stale (a command or option changed): run `make docs`"
    )


SNIPPET = """# A guide

```bash
oxe convert bridge_dataset --src SRC --out data/ --workers 2 \\
    --runner DaskRunner --dask_client_address=HOST:8786
oxe qa data/ --fail-onn error        # a typo of --fail-on
make demo && make tset
$ python -m oxe_pipeline.app.cli demo --seed 3
```

Then `oxe mix build my_mix.toml --data-dirr data/ --out m.json`, `oxe mix biuld M`, and
`oxe convert NAME --src S --out D --not_a_beam_option=1`; `oxe inspect PATH [--json]` is fine,
`oxe qa data/
--fail-at error` wraps.
"""


def test_checker_reports_what_the_cli_and_makefile_lack():
    """A doc naming a flag, a command or a target that does not exist is reported, by line; the
    real ones (and Beam's pass-through options of `oxe convert`) are not."""
    found = command_problems(SNIPPET, cli.main, {"demo", "test"}, beam_passthrough)
    assert found == [
        (6, "oxe qa --fail-onn: no such option"),
        (7, "make tset: no such Makefile target"),
        (8, "oxe demo --seed: no such option"),
        (11, "oxe mix biuld: no such command"),
        (11, "oxe mix build --data-dirr: no such option"),
        (12, "oxe convert --not_a_beam_option: no such option"),
        (13, "oxe qa --fail-at: no such option"),
    ]


def _with_renamed_option(group: click.Group, verb: str, old: str, new: str) -> click.Group:
    """A copy of ``group`` whose command ``verb`` has option ``old`` renamed ``new``."""
    command = group.commands[verb]
    params = [
        click.Option([new], help=p.help) if isinstance(p, click.Option) and old in p.opts else p
        for p in command.params
    ]
    renamed = click.Command(verb, params=params, help=command.help, callback=command.callback)
    return click.Group("oxe", commands={**group.commands, verb: renamed}, params=group.params)


def test_a_renamed_option_fails_the_docs_and_the_reference():
    """Rename `oxe qa --fail-on` in the command: a doc still showing it is reported, and the
    generated reference no longer equals the committed one."""
    renamed = _with_renamed_option(cli.main, "qa", "--fail-on", "--fail-at")
    doc = "Gate CI with `oxe qa data/ --fail-on error`.\n"
    assert command_problems(doc, cli.main, set(), beam_passthrough) == []
    assert command_problems(doc, renamed, set(), beam_passthrough) == [
        (1, "oxe qa --fail-on: no such option")
    ]
    reference = cli_doc.markdown(renamed)
    assert "`--fail-at`" in reference and "`--fail-on`" not in reference
    assert reference != _read("docs/cli.md")


def test_the_reference_lists_every_option_of_every_command():
    text = cli_doc.markdown(cli.main)
    for command, ctx in cli_doc.walk(cli.main, click.Context(cli.main, info_name="oxe")):
        section = text.split(f"## `{ctx.command_path}`\n", 1)[1].split("\n## ", 1)[0]
        for param in command.params:
            names = param.opts if isinstance(param, click.Option) else [param.make_metavar(ctx)]
            assert all(f"`{n}`" in section for n in names), (ctx.command_path, param.name)


def test_link_checker_reports_missing_files_and_headings(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "guide.md").write_text(
        "# Guide\n\n## The `oxe qa` flags\n\n## Use\n\n## Use\n"
    )
    doc = (
        "See [the flags](docs/guide.md#the-oxe-qa-flags), [again](docs/guide.md#use-1),\n"
        "[gone](docs/qa_motion.md), [bad anchor](docs/guide.md#nope), [web](https://x.org/a.md)\n"
        "and `[not a link](nowhere.md)` in code.\n"
    )
    assert link_problems("README.md", doc, str(tmp_path)) == [
        "README.md:2: link to docs/qa_motion.md: docs/qa_motion.md does not exist",
        "README.md:2: link to docs/guide.md#nope: no heading #nope",
    ]


def test_makefile_targets_are_read_from_rules():
    text = "VENV := .venv\n.PHONY: a\nsetup: $(STAMP)\n$(STAMP): x\ndocs: $(STAMP)\n\tcmd: no\n"
    assert makefile_targets(text) == {"setup", "docs"}
