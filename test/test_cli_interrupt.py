"""Ctrl-C (SIGINT at Python's default handler, as in a terminal) that reaches `scene-decider` before a
subcommand handles it (imports, start-up): one line and exit 130, no traceback (review s10 F12)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from scene_decider import cli

REPO = Path(__file__).resolve().parent.parent


def _fake_subcommand(monkeypatch, tmp_path, body: str) -> None:
    (tmp_path / "fake_sub.py").write_text(textwrap.dedent(body))
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("fake_sub", None)
    monkeypatch.setitem(cli.SUBCOMMANDS, "train", ("fake_sub", "a stand-in"))


def test_keyboard_interrupt_in_a_subcommand_is_one_line_and_130(monkeypatch, tmp_path, capsys):
    _fake_subcommand(monkeypatch, tmp_path, "def main(argv):\n    raise KeyboardInterrupt\n")
    assert cli.main(["train"]) == 130
    err = capsys.readouterr().err
    assert err == "scene-decider train: interrupted (Ctrl-C); rerun the same command to resume\n"


def test_an_error_raised_while_ctrl_c_propagated_counts_as_the_interrupt(monkeypatch, tmp_path, capsys):
    """torch's lazy import cut short by Ctrl-C fails with a RecursionError from a half-imported numpy:
    the interrupt, not a bug of the command. An error without a KeyboardInterrupt behind it still raises."""
    _fake_subcommand(monkeypatch, tmp_path, """
        def main(argv):
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt:
                raise RecursionError("maximum recursion depth exceeded")
        """)
    assert cli.main(["train"]) == 130
    assert "interrupted (Ctrl-C)" in capsys.readouterr().err
    _fake_subcommand(monkeypatch, tmp_path, "def main(argv):\n    raise RecursionError('a real bug')\n")
    with pytest.raises(RecursionError, match="a real bug"):
        cli.main(["train"])
    _fake_subcommand(monkeypatch, tmp_path, "import sys\ndef main(argv):\n    sys.exit(7)\n")
    with pytest.raises(SystemExit):
        cli.main(["train"])


@pytest.mark.timeout(60)
def test_sigint_during_the_subcommand_import_in_a_real_process(tmp_path):
    """A process whose subcommand module is still importing (it waits in its import, so the moment is not
    left to luck) gets SIGINT: exit 130 and one line on stderr."""
    (tmp_path / "slow_sub.py").write_text(textwrap.dedent(f"""
        import pathlib, time
        pathlib.Path({str(tmp_path / 'importing')!r}).write_text("")
        time.sleep(30)
        def main(argv):
            return 0
        """))
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from scene_decider import cli; cli.SUBCOMMANDS['train'] = ('slow_sub', ''); sys.exit(cli.main(['train']))")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(REPO)]))
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 40
    while not (tmp_path / "importing").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert (tmp_path / "importing").exists(), proc.communicate()[1]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["scene-decider train: interrupted (Ctrl-C); rerun the same command to resume"]
