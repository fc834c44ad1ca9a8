"""The readers every file kind goes through: regular files only, bounded size and nesting, one error line."""

from __future__ import annotations

import json
import os
import threading

import pytest

from skyharvest import _io, limits
from skyharvest.errors import SkyharvestError


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "scenario.toml"
    os.mkfifo(fifo)
    done = threading.Event()
    out = {}

    def read():
        try:
            _io.read_text(fifo, "scenario")
        except SkyharvestError as exc:
            out["msg"] = str(exc)
        done.set()

    threading.Thread(target=read, daemon=True).start()
    assert done.wait(5), "reading a FIFO blocked"  # open() without O_NONBLOCK waits for a writer for ever
    assert "not a regular file" in out["msg"] and str(fifo) in out["msg"]
    with pytest.raises(SkyharvestError, match="not a regular file"):
        _io.check_regular_file(fifo, "checkpoint")


def test_a_directory_and_a_missing_file_are_one_line(tmp_path):
    with pytest.raises(SkyharvestError, match="a directory"):
        _io.read_text(tmp_path, "city")
    with pytest.raises(SkyharvestError, match="unreadable city") as exc:
        _io.read_text(tmp_path / "nope.json", "city")
    assert "\n" not in str(exc.value)


def test_size_limits_are_the_given_ones(tmp_path):
    f = tmp_path / "s.json"
    f.write_bytes(b"x" * 101)
    assert len(_io.read_regular_bytes(f, "summary", max_bytes=101)) == 101
    with pytest.raises(SkyharvestError, match="101 bytes is over the limit of 100 bytes"):
        _io.read_regular_bytes(f, "summary", max_bytes=100)
    with pytest.raises(SkyharvestError, match="over the limit of 100 bytes"):
        _io.check_regular_file(f, "log", max_bytes=100)
    assert _io.check_regular_file(f, "log", max_bytes=101) == f


def test_text_that_is_not_utf8_names_the_byte(tmp_path):
    f = tmp_path / "a.toml"
    f.write_bytes(b"ab\xffc")
    with pytest.raises(SkyharvestError, match="not UTF-8 text: byte 2"):
        _io.read_text(f, "scenario")


@pytest.mark.parametrize("text, depth", [
    ("", 0), ("x = 1", 0), ("[a]\nb = [1, [2, [3]]]", 3), ('{"a": {"b": [[]]}}', 4),
    ('a = "[[[[[["\nb = [1]', 1), ("a = '{{{{'\n", 0), ('{"k": "]]\\"[["}', 1), ("[[x]]\n[[x]]", 2),
])
def test_nesting_depth_against_hand_counts(text, depth):
    assert _io.nesting_depth(text) == depth


def test_over_nested_json_is_refused_before_the_parser(tmp_path):
    f = tmp_path / "summary.json"
    f.write_text("[" * (limits.MAX_NESTING + 1) + "]" * (limits.MAX_NESTING + 1))
    with pytest.raises(SkyharvestError, match=f"nested deeper than {limits.MAX_NESTING} levels"):
        _io.read_json_object(f, "run summary")
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps({"a": [[1]]}))
    assert _io.read_json_object(ok, "run summary") == {"a": [[1]]}


def test_a_failed_write_names_the_destination_not_the_temporary_file(tmp_path):
    dest = tmp_path / "result.json"

    def fail(tmp):
        raise OSError(28, "No space left on device", str(tmp))

    with pytest.raises(SkyharvestError) as exc:
        _io.atomic_write(dest, fail)
    msg = str(exc.value)
    assert msg.startswith(str(dest)) and "No space left" in msg and ".tmp" not in msg
    assert list(tmp_path.iterdir()) == []  # the temporary file is gone, nothing half-written


def test_the_cli_turns_memory_errors_into_one_line(monkeypatch, capsys):
    from skyharvest import cli

    def boom(args):
        raise MemoryError

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    args = parser.parse_args(["oracle", "paper"])
    monkeypatch.setattr(args, "run", boom, raising=False)
    monkeypatch.setattr(parser, "parse_args", lambda argv=None: args)
    assert cli.main(["oracle", "paper"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "out of memory" in err
