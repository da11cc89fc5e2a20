"""Outputs and input sizes under faults (issue 25.9, 25.10): a signal between a temporary file's
creation and its rename."""

from __future__ import annotations

import os
import signal

import pytest

from flexarm import cli
from flexarm.io import PART_SUFFIX, atomic_path


def test_a_signal_right_after_the_temporary_file_is_created_leaves_none(tmp_path, monkeypatch):
    """Issue 25.10: test_signal_stops_a_batch_cleanly_and_it_resumes[serial SIGTERM] once left
    records/0/.3.json.*.part: SIGTERM (raised as an exception, as the command line has it)
    arriving just after the temporary file exists, before the writer could know its name."""
    real_open = os.open

    def open_then_signal(path, *args, **kwargs):
        fd = real_open(path, *args, **kwargs)
        if os.fspath(path).endswith(PART_SUFFIX):
            signal.raise_signal(signal.SIGTERM)
        return fd

    old = signal.signal(signal.SIGTERM, cli._terminate)
    try:
        monkeypatch.setattr(os, "open", open_then_signal)
        with pytest.raises(cli._Terminated):
            with atomic_path(tmp_path / "3.json") as tmp:
                tmp.write_text("{}")
    finally:
        monkeypatch.undo()
        signal.signal(signal.SIGTERM, old)
    assert list(tmp_path.iterdir()) == []

