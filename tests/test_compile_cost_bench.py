"""bench/compile_cost.py: alternating fresh processes, medians per contender; bad input."""

import json

from helpers import assert_refused

import bench.compile_cost as compile_cost


def test_the_contenders_alternate_after_a_warm_up_of_each_and_the_medians(monkeypatch, capsys):
    calls: list[tuple[str, str]] = []

    def measure_once(contender: str, cache_dir: str) -> dict[str, float]:
        calls.append((contender, cache_dir))
        value = float(len(calls))
        return {"first_wall_s": value, "first_cpu_s": 2 * value, "later_ms": 10.0}

    monkeypatch.setattr(compile_cost, "measure_once", measure_once)
    compile_cost.main(["--rounds=3", "--json"])
    medians = json.loads(capsys.readouterr().out)
    assert [name for name, _ in calls] == ["cached", "uncached"] * 4  # warm-up, 3 rounds
    assert len({cache_dir for _, cache_dir in calls}) == 1  # one shared compiler cache
    # cached: calls 3, 5, 7; uncached: 4, 6, 8
    assert medians == {
        "cached": {"first_wall_s": 5.0, "first_cpu_s": 10.0, "later_ms": 10.0},
        "uncached": {"first_wall_s": 6.0, "first_cpu_s": 12.0, "later_ms": 10.0},
    }


def test_rounds_below_one_are_one_line_and_exit_code_2(capsys):
    message = "bench.compile_cost: error: argument --rounds: must be >= 1, got 0"
    assert_refused(compile_cost.main, ["--rounds=0"], message, capsys)
