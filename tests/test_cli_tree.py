"""The one parser tree of ``pspm`` (the relay and ``sweep plot`` among its sub-commands), the one
parser per kind of value (``pspm.parse``), the one missing-extra exception, and a closed output
pipe (``pspm list | head -1``) that is not an error."""
import argparse
import os
import subprocess
import sys

import pytest
from conftest import run_cli

from pspm import cli, parse
from pspm.extras import MissingExtra


def _subcommands(p):
    return next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices


def test_relay_and_sweep_plot_are_sub_commands_of_the_one_parser():
    top = _subcommands(cli._parser())
    assert {"relay", "sweep", "side", "teleop"} <= set(top)
    assert set(_subcommands(top["sweep"])) == {"run", "plot"}
    assert top["relay"].prog == "pspm relay"


def test_sweep_spec_is_short_for_sweep_run():
    assert cli._argv(["sweep", "delay-gain", "--out", "d"]) == ["sweep", "run", "delay-gain", "--out", "d"]
    assert cli._argv(["sweep", "plot", "d"]) == ["sweep", "plot", "d"]
    a = cli._parser().parse_args(cli._argv(["sweep", "plot", "d", "--x", "k"]))
    assert (a.cmd, a.sweep_cmd, a.dir, a.x) == ("sweep", "plot", "d", "k")


@pytest.mark.parametrize("text, want", [("127.0.0.1:9000", ("127.0.0.1", 9000)), ("[::1]:9", ("::1", 9)),
                                        ("h:0", ValueError), ("h", ValueError), ("::1:9", ValueError),
                                        ("h:65536", ValueError), ("h:x", ValueError)])
def test_hostport(text, want):
    if want is ValueError:
        with pytest.raises(ValueError, match="HOST:PORT|port"):
            parse.hostport(text)
    else:
        assert parse.hostport(text) == want
    assert parse.hostport("h:0", allow_zero=True) == ("h", 0)


@pytest.mark.parametrize("text", ["0", "-1", "nan", "inf", "x", ""])
def test_duration_refuses(text):
    with pytest.raises(ValueError, match="duration"):
        parse.duration(text)


@pytest.mark.parametrize("text", ["5:2", "1:1", "-1:2", "1", "a:b", "0:inf"])
def test_partition_refuses(text):
    with pytest.raises(ValueError, match="T0:T1"):
        parse.partition(text)


def test_partition_and_duration_accept():
    assert parse.partition("0.5:2") == (0.5, 2.0)
    assert parse.duration("1.5") == 1.5


@pytest.mark.parametrize("argv", [
    ["side", "master", "teleop-demo", "--bind", "127.0.0.1:0", "--peer", "127.0.0.1:9", "--out", "o",
     "--duration", "-1"],
    ["relay", "--config", "contact", "--listen-master", "127.0.0.1:0", "--listen-slave", "127.0.0.1:0",
     "--master", "127.0.0.1:9", "--slave", "127.0.0.1:9", "--duration", "-1"],
    ["bench", "--lateness", "--seconds", "-1"],
])
def test_every_duration_option_has_the_one_parser(argv, capsys):
    assert run_cli(*argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--" in err[-1] and "(a duration)" in err[-1]


@pytest.mark.parametrize("argv", [
    ["teleop", "teleop-demo", "--out", "o", "--partition", "5:2"],
    ["relay", "--config", "contact", "--listen-master", "127.0.0.1:0", "--listen-slave", "127.0.0.1:0",
     "--master", "127.0.0.1:9", "--slave", "127.0.0.1:9", "--partition", "5:2"],
])
def test_every_partition_option_has_the_one_parser(argv, capsys):
    assert run_cli(*argv) == 2
    assert "expected T0:T1 in seconds" in capsys.readouterr().err.strip().splitlines()[-1]


def test_old_extra_classes_are_the_one_missing_extra():
    from pspm.dashboard import DependencyNotInstalled as Dash
    from pspm.interop.foxglove_live import DependencyNotInstalled as Foxglove
    from pspm.interop.mcap_export import DependencyNotInstalled as Mcap
    from pspm.runtime.forcedimension import DependencyNotInstalled as ForceDimension
    from pspm.runtime.openhaptics import DependencyNotInstalled as Haptics
    from pspm.sweep.store import DependencyNotInstalled as Sweep

    for cls, extra in ((Dash, "dashboard"), (Haptics, "openhaptics"), (Sweep, "sweep"), (Mcap, "mcap"),
                       (Foxglove, "foxglove"), (ForceDimension, "forcedimension")):
        assert issubclass(cls, MissingExtra) and issubclass(cls, ImportError) and cls.extra == extra


def test_a_missing_extra_is_one_error_line_and_exit_2(monkeypatch, capsys):
    def missing(a):
        raise MissingExtra("pspm list needs the 'x' extra: pip install 'pspm[x]'")
    monkeypatch.setattr(cli, "_cmd_list", missing)
    assert run_cli("list") == 2
    assert capsys.readouterr().err.strip().splitlines() == ["pspm: error: pspm list needs the 'x' extra: "
                                                            "pip install 'pspm[x]'"]


def test_a_plain_import_error_is_not_taken_for_a_missing_extra(monkeypatch):
    def broken(a):
        raise ImportError("a bug, not an extra")
    monkeypatch.setattr(cli, "_cmd_list", broken)
    with pytest.raises(ImportError, match="a bug"):
        run_cli("list")


def test_list_into_a_closed_pipe_exits_0_quietly():
    """``pspm list | head -1``: the reader leaves after one line; pspm ends with 0 and says nothing
    (a BrokenPipeError is an OSError: it must not be reported as one).  Unbuffered, so that every
    line after the first meets the closed pipe."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    pspm = subprocess.Popen([sys.executable, "-m", "pspm", "list"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env)
    head = subprocess.Popen(["head", "-1"], stdin=pspm.stdout, stdout=subprocess.PIPE)
    pspm.stdout.close()            # head alone holds the read end now
    first, _ = head.communicate(timeout=300)
    err = pspm.stderr.read()
    pspm.stderr.close()
    assert pspm.wait(timeout=300) == 0, err
    assert err == b""
    assert len(first.splitlines()) == 1
