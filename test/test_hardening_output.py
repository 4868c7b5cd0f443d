"""vmpc-eval and vmpc-analyze with an output they cannot write (issue 13, item 7): one line,
exit code 2, nothing left behind (no staging directory, no directory they created); SIGTERM
during vmpc-eval leaves no `.vmpc-eval-*` staging directory. A full disk and a read-only file
system are injected (ENOSPC / EROFS from the write or mkdir calls: they need no root); a file
in the way of --out is a real one."""

from __future__ import annotations

import errno
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_bag_analysis import write_bag

from vmpc_ros.tools import analyze, evaluate

BIN = Path(sys.executable).parent


def short_road(tmp_path: Path, length: float = 30.0) -> Path:
    road = tmp_path / "road.csv"
    xs = [0.5 * i for i in range(int(length / 0.5) + 1)]
    road.write_text("x,y\n" + "".join(f"{x},0\n" for x in xs))
    return road


def eval_args(road: Path, out: Path) -> list[str]:
    return ["--path-file", str(road), "--speed-kmh", "30", "--plant", "st", "--controller",
            "vmpc", "--out", str(out), "--quiet"]


def refuse(monkeypatch, name: str, code: int, text: str, on=lambda self: True):
    """Make Path.<name> raise OSError(code) for the paths `on` picks."""
    original = getattr(Path, name)

    def failing(self, *args, **kwargs):
        if on(self):
            raise OSError(code, text, str(self))
        return original(self, *args, **kwargs)
    monkeypatch.setattr(Path, name, failing)


def one_line(capsys) -> str:
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def test_eval_with_a_full_disk_says_so_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    road = short_road(tmp_path)
    out = tmp_path / "new" / "out"
    refuse(monkeypatch, "write_text", errno.ENOSPC, "No space left on device",
           on=lambda p: p.name == "report.md")
    with pytest.raises(SystemExit) as exc:
        evaluate.main(eval_args(road, out))
    assert exc.value.code == 2
    line = one_line(capsys)
    assert line.startswith("vmpc-eval: error: cannot write ") and "report.md: No space left " \
        "on device (nothing written to " in line, line
    assert not (tmp_path / "new").exists()     # the directories it created are gone too


def test_eval_on_a_read_only_file_system_says_so_and_leaves_nothing(tmp_path, monkeypatch,
                                                                     capsys):
    road = short_road(tmp_path)
    out = tmp_path / "ro" / "out"
    refuse(monkeypatch, "mkdir", errno.EROFS, "Read-only file system")
    with pytest.raises(SystemExit) as exc:
        evaluate.main(eval_args(road, out))
    assert exc.value.code == 2
    assert one_line(capsys) == (f"vmpc-eval: error: --out {out}: cannot create it (Read-only "
                                "file system)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["road.csv"]


def test_eval_with_a_file_in_the_way_is_one_line_in_a_real_process(tmp_path):
    road = short_road(tmp_path)
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "out"
    proc = subprocess.run([str(BIN / "vmpc-eval"), *eval_args(road, out)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"vmpc-eval: error: --out {out}: cannot create it (Not a directory)"]


def test_analyze_with_a_full_disk_says_so_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    bag = tmp_path / "bag"
    write_bag(bag)
    out = tmp_path / "out"
    refuse(monkeypatch, "write_text", errno.ENOSPC, "No space left on device",
           on=lambda p: p.name == "metrics.json")
    with pytest.raises(SystemExit) as exc:
        analyze.main([str(bag), "--out", str(out)])
    assert exc.value.code == 2
    line = one_line(capsys)
    assert line.startswith("vmpc-analyze: error: cannot write ") and "No space left" in line
    assert not out.exists()
    # an existing --out keeps what it had, and gets nothing
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    with pytest.raises(SystemExit):
        analyze.main([str(bag), "--out", str(out)])
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]


def test_sigterm_during_eval_leaves_no_staging_directory(tmp_path):
    road = short_road(tmp_path, length=3000.0)     # minutes of simulation: still running
    out = tmp_path / "out"
    proc = subprocess.Popen([str(BIN / "vmpc-eval"), *eval_args(road, out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and not list(out.glob(".vmpc-eval-*")):
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.05)
        assert list(out.glob(".vmpc-eval-*")), "no staging directory appeared"
        time.sleep(0.5)                              # inside the runs
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 128 + signal.SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not out.exists(), sorted(p.name for p in out.iterdir())
