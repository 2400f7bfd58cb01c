"""bench/replay_speed.py: both buffers get the same work; the report; bad counts refused."""

import json

from helpers import assert_refused
from test_train_resume import assert_same_state

from bench.replay_speed import buffers, contenders, main


def test_the_two_buffers_do_the_same_work():
    torchrl, uniform = buffers(capacity=20_050)  # the writes below wrap it
    for step in contenders(torchrl, uniform).values():
        for _ in range(13):
            step()
    assert torchrl.write_count == uniform.write_count == 20_000 + 13 * 5
    stored = len(uniform)
    assert_same_state(torchrl.storage[:stored].exclude("index").to_dict(),
                      uniform.data[:stored].to_dict(), "after the calls")  # fmt: skip
    assert_same_state(torchrl.sample().to_dict(), uniform.sample().to_dict(), "a sample")


def test_the_report_has_every_call_of_each_buffer(capsys):
    main(["--rounds=1", "--calls=3", "--json"])
    medians = json.loads(capsys.readouterr().out)
    assert sorted(medians) == sorted(f"{call}_{buffer}" for call in ("add", "extend4", "sample")
                                     for buffer in ("torchrl", "uniform"))  # fmt: skip
    assert all(value > 0 for value in medians.values())


def test_a_count_below_one_is_one_line_and_exit_code_2(capsys):
    message = "bench.replay_speed: error: argument --rounds: must be >= 1, got 0"
    assert_refused(main, ["--rounds=0"], message, capsys)
