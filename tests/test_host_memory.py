"""The host allocator for JAX verbs: which environment it sets, that the restart keeps the
command line, and that XLA's large buffers stop being page-faulted in at every call."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from oxe_pipeline.core import host_memory
from oxe_pipeline.core.host_memory import allocator_env

TIMEOUT_S = 120


def _clean_env() -> dict[str, str]:
    drop = ("OXE_ALLOCATOR", "OXE_ALLOCATOR_APPLIED", "LD_PRELOAD", "GLIBC_TUNABLES")
    return {k: v for k, v in os.environ.items() if k not in drop}


def test_tcmalloc_is_preloaded_when_found_and_an_existing_preload_is_kept():
    assert allocator_env({}, lambda: "libtc.so.4") == {
        "LD_PRELOAD": "libtc.so.4",
        "TCMALLOC_LARGE_ALLOC_REPORT_THRESHOLD": str(1 << 40),  # no report per 1 GiB buffer
        "OXE_ALLOCATOR_APPLIED": "tcmalloc",
    }
    assert allocator_env({"LD_PRELOAD": "libother.so"}, lambda: "libtc.so.4")["LD_PRELOAD"] == (
        "libtc.so.4:libother.so"
    )
    assert allocator_env({"LD_PRELOAD": "/x/libtcmalloc.so"}, lambda: "libtc.so.4") == {
        "OXE_ALLOCATOR_APPLIED": "tcmalloc"
    }


def test_without_tcmalloc_the_huge_page_tunable_is_added_to_the_others():
    assert allocator_env({}, lambda: None, lambda: "madvise") == {
        "GLIBC_TUNABLES": "glibc.malloc.hugetlb=1",
        "OXE_ALLOCATOR_APPLIED": "glibc-hugetlb",
    }
    env = allocator_env(
        {"GLIBC_TUNABLES": "glibc.malloc.arena_max=2"}, lambda: None, lambda: "always"
    )
    assert env["GLIBC_TUNABLES"] == "glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1"
    # with THP off the tunable would do nothing, so nothing is changed (nor claimed)
    assert allocator_env({}, lambda: None, lambda: "never") == {}


def test_huge_pages_can_be_asked_for_even_where_tcmalloc_is_installed():
    env = allocator_env({"OXE_ALLOCATOR": "glibc-hugetlb"}, lambda: "libtc.so.4")
    assert env == {
        "GLIBC_TUNABLES": "glibc.malloc.hugetlb=1",
        "OXE_ALLOCATOR_APPLIED": "glibc-hugetlb",
    }


@pytest.mark.parametrize(
    "environ",
    [{"OXE_ALLOCATOR": "system"}, {"OXE_ALLOCATOR_APPLIED": "tcmalloc"}],
    ids=["opted out", "already applied"],
)
def test_the_opt_out_or_an_applied_choice_changes_nothing(environ):
    assert allocator_env(environ, lambda: "libtc.so.4") == {}


def test_a_bad_request_names_the_variable_and_the_choices():
    with pytest.raises(ValueError, match="OXE_ALLOCATOR='jemalloc': use one of auto"):
        allocator_env({"OXE_ALLOCATOR": "jemalloc"})
    with pytest.raises(ValueError, match="no tcmalloc library is installed"):
        allocator_env({"OXE_ALLOCATOR": "tcmalloc"}, lambda: None)


_PROBE = textwrap.dedent(
    """
    import os, sys
    from oxe_pipeline.core import host_memory
    host_memory.reexec_with_fast_allocator()
    maps = open("/proc/self/maps").read()
    print(host_memory.current_allocator(), " ".join(sys.argv[1:]), "tcmalloc" in maps)
    """
)


def _run(script: str, tmp_path, env: dict[str, str], *args: str) -> str:
    path = tmp_path / "probe.py"
    path.write_text(script)
    out = subprocess.run(
        [sys.executable, str(path), *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=True,
    )
    return out.stdout.strip()


def test_the_restart_keeps_the_command_line_and_loads_the_choice(tmp_path):
    words = _run(_PROBE, tmp_path, _clean_env(), "a", "--b=1").split()
    choice, args, loaded = words[0], " ".join(words[1:-1]), words[-1]
    thp_on = host_memory.transparent_huge_pages() != "never"
    want = "tcmalloc" if host_memory.find_tcmalloc() else "glibc-hugetlb" if thp_on else "system"
    assert choice == want and args == "a --b=1"
    assert loaded == str(want == "tcmalloc")
    assert _run(_PROBE, tmp_path, {**_clean_env(), "OXE_ALLOCATOR": "system"}, "x") == (
        "system x False"
    )


_FAULTS = textwrap.dedent(
    """
    import resource, sys
    from oxe_pipeline.core import host_memory
    host_memory.reexec_with_fast_allocator()
    import jax, jax.numpy as jnp
    f = jax.jit(lambda x: jnp.sum(x @ x.T))  # a matmul's [8192, 8192] output: 256 MiB
    x = jnp.ones((8192, 8))
    f(x).block_until_ready(); f(x).block_until_ready()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(5):
        f(x).block_until_ready()
    print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5)
    print(host_memory.current_allocator(), file=sys.stderr)
    """
)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc and tcmalloc: Linux")
@pytest.mark.parametrize("choice", ["tcmalloc", "glibc-hugetlb"])
def test_the_fast_allocators_stop_refaulting_xlas_buffers(tmp_path, choice):
    """A jitted call with a 256 MiB temporary: under the system malloc each call faults its
    65,536 pages in again; under either fast allocator a small fraction of that."""
    if choice == "tcmalloc" and not host_memory.find_tcmalloc():
        pytest.skip("no tcmalloc on this machine (Debian/Ubuntu: libtcmalloc-minimal4)")
    system = float(_run(_FAULTS, tmp_path, {**_clean_env(), "OXE_ALLOCATOR": "system"}, "x"))
    if system < 10_000:
        pytest.skip(f"this machine's malloc does not refault ({system:.0f} faults a call)")
    if choice == "glibc-hugetlb" and host_memory.transparent_huge_pages() == "never":
        pytest.skip("transparent huge pages are off on this machine")
    fast = float(_run(_FAULTS, tmp_path, {**_clean_env(), "OXE_ALLOCATOR": choice}, "fast"))
    assert fast < system / 10, (fast, system)


@pytest.mark.parametrize(
    "preload", ["/usr/lib/libjemalloc.so.2", "libmimalloc.so", "/usr/lib/gcc/libasan.so.8"]
)
@pytest.mark.parametrize("request_", ["auto", "glibc-hugetlb"])
def test_a_users_own_allocator_or_sanitizer_preload_is_left_alone(preload, request_):
    env = {"LD_PRELOAD": preload, "OXE_ALLOCATOR": request_}
    changes = allocator_env(env, lambda: "libtc.so.4", lambda: "madvise")
    assert "LD_PRELOAD" not in changes and "GLIBC_TUNABLES" not in changes
    assert changes["OXE_ALLOCATOR_APPLIED"].startswith("preloaded:")


def test_tcmalloc_recorded_but_not_loaded_is_reported_as_the_system_allocator(monkeypatch):
    """This test process has no tcmalloc mapped: a record saying tcmalloc is not believed."""
    monkeypatch.setenv("OXE_ALLOCATOR_APPLIED", "tcmalloc")
    assert not host_memory.tcmalloc_loaded()
    assert host_memory.current_allocator() == "system (tcmalloc did not load)"
    monkeypatch.setenv("OXE_ALLOCATOR_APPLIED", "glibc-hugetlb")
    assert host_memory.current_allocator() == "glibc-hugetlb"


def test_the_opt_out_is_in_the_jax_verbs_help():
    from click.testing import CliRunner

    from oxe_pipeline.app.cli import main

    for verb in (["train"], ["demo"], ["mix", "learn"]):
        text = CliRunner().invoke(main, [*verb, "--help"]).output
        assert "OXE_ALLOCATOR=system" in text, verb
