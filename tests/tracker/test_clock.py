"""tracker/clock.py: the stage clock the demo and the benchmarks share."""

from __future__ import annotations

import pytest

from tracker.clock import StageClock


def test_stages_are_recorded_and_printed():
    lines: list[str] = []
    clock = StageClock("demo", log=lines.append)
    with clock.stage("train"):
        pass
    with pytest.raises(ValueError), clock.stage("track"):
        raise ValueError("failed")  # a failed stage is not recorded
    t0 = clock.start
    clock.record("train again", t0)
    assert [n for n, _ in clock.stages] == ["train", "train again"]
    assert all(s >= 0 for _, s in clock.stages)
    assert clock.total("train") == pytest.approx(sum(s for _, s in clock.stages))
    assert len(lines) == 2 and lines[0].startswith("[demo ") and "] train: " in lines[0]


def test_quiet_clock_prints_nothing(capsys):
    clock = StageClock("bench", quiet=True)
    with clock.stage("x"):
        pass
    assert capsys.readouterr().out == "" and clock.elapsed() >= 0
