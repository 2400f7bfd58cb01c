"""bench/efficient_cost.py: every contender runs real updates; the run's update counts."""

import json

import pytest
from helpers import assert_refused

from bench.efficient_cost import main


def test_each_method_updates_and_counts_the_updates_of_a_run(capsys):
    argv = ["--libs=tqc_rl,tqc_rl_crossq,sb3_crossq_256", "--rounds=2", "--updates=3",
            "--warmup=1", "--steps=20000", "--no-compile", "--json"]  # fmt: skip
    assert main(argv) == 0
    results = json.loads(capsys.readouterr().out)
    assert list(results) == ["tqc_rl", "tqc_rl_crossq", "sb3_crossq_256"]
    # (steps - first update) x UTD: 10 000 and 5000 random steps, sb3's 100
    counts = {lib: row["updates_per_run"] for lib, row in results.items()}
    assert counts == {"tqc_rl": 10_000, "tqc_rl_crossq": 15_000, "sb3_crossq_256": 19_900}
    for row in results.values():
        assert len(row["per_round_ms"]) == 2 and min(row["per_round_ms"]) > 0
        hours = row["updates_per_run"] * row["ms_per_update"] / 3.6e6
        assert row["update_hours_per_run"] == pytest.approx(hours)
        assert row["update_hours_comparison"] == pytest.approx(6 * hours)


@pytest.mark.parametrize("argv, message", [(["--libs=sb3"], "unknown lib sb3"),
                                           (["--updates=0"], "must be >= 1"),
                                           (["--warmup=-1"], "must be >= 0")])  # fmt: skip
def test_bad_arguments_give_one_line_and_exit_code_2(argv, message, capsys):
    assert_refused(main, argv, message, capsys)
