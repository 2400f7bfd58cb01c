"""bench/env_step.py: every path steps the env; the report's arithmetic."""

import json

import pytest
from helpers import assert_refused

from bench.env_step import main


def test_every_path_steps_and_the_overhead_is_the_difference(capsys):
    assert main(["--tasks=Hopper-v5,FetchReach-v4", "--rounds=1", "--steps=30", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert list(results) == ["Hopper-v5", "FetchReach-v4"]
    for row in results.values():
        assert row["gymnasium_us"] > 0
        for path in ("torchrl",):
            assert row[f"{path}_us"] > 0
            overhead = row[f"{path}_us"] - row["gymnasium_us"]
            assert row[f"{path}_overhead_us"] == pytest.approx(overhead)
            assert row[f"{path}_ratio"] == pytest.approx(row[f"{path}_us"] / row["gymnasium_us"])


def test_an_unknown_task_is_one_line_and_exit_code_2(capsys):
    assert_refused(main, ["--tasks=Pendulum-v1"], "unknown task Pendulum-v1", capsys)
