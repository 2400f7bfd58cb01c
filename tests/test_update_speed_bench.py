"""bench.update_speed's matmul bounds count the matmuls a real update runs; bench.loop_speed,
bench.eval_speed and bench.train_speed run."""

import json

import pytest
from torch.profiler import profile

from bench import eval_speed, loop_speed, train_speed
from bench.update_speed import (
    PAPER,
    make_all_matmuls,
    make_updater,
    random_transitions,
    torchrl_buffer,
)

MATMULS = {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm"}


def matmul_flops(step) -> tuple[int, int]:
    """(number of matmul ops, their multiply-adds) that ``step()`` runs."""
    with profile(record_shapes=True) as prof:
        step()
    count, flops = 0, 0
    for event in prof.events():
        if event.name not in MATMULS:
            continue
        shapes = [s for s in event.input_shapes if len(s) >= 2]
        a, b = shapes[-2:]  # the two factors (addmm / baddbmm lead with the bias)
        batch = a[0] if len(a) == 3 else 1
        count += 1
        flops += batch * a[-2] * a[-1] * b[-1]
    return count, flops


def test_all_matmuls_are_the_matmuls_of_one_eager_update() -> None:
    updater = make_updater(compile=False, sizes=PAPER)
    batch = torchrl_buffer(random_transitions(1000), "cpu", PAPER.batch).sample()
    updater.step(batch.clone())  # Adam's lazy state
    update = matmul_flops(lambda: updater.step(batch.clone()))
    assert update == matmul_flops(make_all_matmuls())
    assert update[0] == 34


def test_loop_speed_bench_times_both_phases(capsys) -> None:
    assert loop_speed.main(["--chunk", "20", "--rounds", "2"]) == 0
    timings = json.loads(capsys.readouterr().out)
    assert set(timings) == {"random", "learning"}
    assert all(len(chunks) == 2 and all(t > 0 for t in chunks) for chunks in timings.values())
    with pytest.raises(SystemExit):  # more steps than the random phase holds
        loop_speed.main(["--chunk", "600", "--rounds", "3"])
    assert loop_speed.main(["--chunk", "20", "--rounds", "1", "--num-envs", "4"]) == 0
    assert set(json.loads(capsys.readouterr().out)) == {"random", "learning"}
    with pytest.raises(SystemExit):  # 3 envs do not fit chunks of 20 steps
        loop_speed.main(["--chunk", "20", "--rounds", "1", "--num-envs", "3"])


def test_eval_speed_bench_times_every_contender(capsys) -> None:
    assert eval_speed.main(["--task", "Pendulum-v1", "--rounds", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["us_per_step"]) == {"tqc_rl", "sb3"}
    assert all(len(v) == 1 and v[0] > 0 for v in result["us_per_step"].values())
    assert result["tqc_rl_over_sb3"] > 0


def test_train_speed_bench_splits_the_wall_time_of_both(capsys) -> None:
    argv = ["--smoke", "--rounds", "1", "--steps", "20", "--eval-interval", "10"]
    assert train_speed.main([*argv, "--eval-episodes", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["wall_time_shares"]) == {"tqc_rl", "sb3-contrib"}
    for name, shares in result["wall_time_shares"].items():
        assert list(shares) == list(train_speed.SHARES)
        assert all(0 <= share <= 1 for share in shares.values()), (name, shares)
        assert sum(shares.values()) == pytest.approx(1)
        assert shares["update"] > 0 and shares["collection"] > 0 and shares["evaluation"] > 0
        assert result["eval_env_steps_per_s"][name] > 0
        assert result["env_steps_per_s"][name][0] > 0
