"""``minireg train`` starts itself again with jemalloc preloaded where the machine has it."""

import sys

import pytest

from minireg import allocator

LIB = allocator.JEMALLOC_PATHS[0]


def there(path):
    return path == LIB


def test_preloads_jemalloc_with_its_conf_before_other_preloads():
    env = allocator.jemalloc_env({"LD_PRELOAD": "/x/other.so", "PATH": "/bin"}, "linux", there)
    assert env["LD_PRELOAD"] == f"{LIB} /x/other.so"
    assert env["MALLOC_CONF"] == allocator.MALLOC_CONF
    assert env["PATH"] == "/bin"


def test_a_users_malloc_conf_is_kept():
    env = allocator.jemalloc_env({"MALLOC_CONF": "narenas:1"}, "linux", there)
    assert env["MALLOC_CONF"] == "narenas:1" and env["LD_PRELOAD"] == LIB


@pytest.mark.parametrize("environ, platform, exists", [
    ({}, "darwin", there),  # not Linux
    ({"MINIREG_JEMALLOC": "0"}, "linux", there),  # switched off
    ({"LD_PRELOAD": LIB}, "linux", there),  # already preloaded (the started-again process)
    ({}, "linux", lambda path: False),  # not installed
])
def test_nothing_changes_where_it_should_not(environ, platform, exists):
    assert allocator.jemalloc_env(environ, platform, exists) is None


def test_reexec_runs_the_same_command_line(monkeypatch):
    calls = []
    monkeypatch.setattr(allocator, "jemalloc_env", lambda environ: {"LD_PRELOAD": LIB})
    monkeypatch.setattr(sys, "orig_argv", [sys.executable, "-m", "minireg.cli", "train", "--x"])
    allocator.reexec_with_jemalloc(execve=lambda *a: calls.append(a))
    assert calls == [(sys.executable, [sys.executable, "-m", "minireg.cli", "train", "--x"],
                      {"LD_PRELOAD": LIB})]


@pytest.mark.parametrize("from_shell", [True, False])
def test_only_a_train_command_line_reexecs(monkeypatch, tmp_path, from_shell):
    from minireg import cli
    argv = ["train", "--recipe", "tudl/rpmnet", "--out", str(tmp_path / "run")]
    calls = []
    monkeypatch.setattr(cli, "reexec_with_jemalloc", lambda: calls.append("reexec"))
    monkeypatch.setitem(cli.COMMANDS, "train", lambda args: calls.append("train") or 0)
    monkeypatch.setattr(sys, "argv", ["minireg", *argv])
    assert cli.main(None if from_shell else argv) == 0
    assert calls == (["reexec", "train"] if from_shell else ["train"])
