"""Goal-conditioned components: hindsight relabelling, success rate, normalisation, goal envs."""

from __future__ import annotations

import importlib.util

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from tqc_rl.goals import (
    HindsightRelabeller,
    RunningNormalizer,
    episode_success,
    success_rate,
)
from tqc_rl.goals.her import goal_sources
from tqc_rl.replay import UniformReplayBuffer

GOAL = 2  # goal size of the hand-made episodes
DESIRED = [50.0, 50.0]  # their desired goal


def achieved(write: int) -> list[float]:
    """The ``("next", "achieved_goal")`` of write number ``write`` in the hand-made data."""
    return [float(write), -float(write)]


def reward_fn(achieved_goal, desired_goal):
    return -(achieved_goal - desired_goal).abs().sum(-1, keepdim=True)


def hand_made_buffer(
    lengths: list[int],
    capacity: int,
    last_running: bool = False,
    unmarked: tuple = (),
    generator: torch.Generator | None = None,
):
    """A buffer written with consecutive episodes of ``lengths`` (the last one still
    running when ``last_running``; those numbered in ``unmarked`` end without a done flag,
    as when the loop drops a non-finite step and resets); write ``w`` reaches
    ``achieved(w)``. Returns the buffer and each write's episode (its write numbers).

    TorchRL's buffer, or with ``generator`` the loop's ``UniformReplayBuffer`` drawing
    from it."""
    rows, episodes, write = [], [], 0
    for number, length in enumerate(lengths):
        episode = list(range(write, write + length))
        episodes += [episode] * length
        for step, w in enumerate(episode):
            running = last_running and number == len(lengths) - 1
            ends = step == length - 1 and not running and number not in unmarked
            rows.append((w, step, ends))
        write += length
    n = len(rows)
    observation = torch.tensor([[float(w), *DESIRED] for w, _, _ in rows])
    done = torch.tensor([[ends] for _, _, ends in rows])
    data = TensorDict(
        {
            "observation": observation,
            "step_count": torch.tensor([[step] for _, step, _ in rows]),
            "action": torch.zeros(n, 1),
            "next": {
                "observation": observation + torch.tensor([1.0, 0.0, 0.0]),
                "achieved_goal": torch.tensor([achieved(w) for w, _, _ in rows]),
                "reward": reward_fn(
                    torch.tensor([achieved(w) for w, _, _ in rows]), torch.tensor(DESIRED)
                ),  # fmt: skip
                "done": done,
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": done,
            },
        },
        batch_size=[n],
    )
    if generator is None:
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity), batch_size=4)
    else:
        buffer = UniformReplayBuffer(capacity, batch_size=6, generator=generator)
    buffer.extend(data)
    return buffer, episodes


def every_slot(buffer: TensorDictReplayBuffer):
    """A batch of every stored slot, in slot order, with its ``index``."""
    index = torch.arange(len(buffer.storage))
    return buffer.storage[index].set("index", index), index


def relabel_all(buffer, strategy: str, seed: int = 0):
    """Every slot relabelled (``n_sampled_goal`` so large that all are); its goals."""
    relabeller = HindsightRelabeller(reward_fn, GOAL, max_episode_steps=5, strategy=strategy,
                                     n_sampled_goal=10**9)  # fmt: skip
    batch, _ = every_slot(buffer)
    out = relabeller.relabel(batch, buffer, torch.Generator().manual_seed(seed))
    return out


def test_final_goals_and_rewards_exactly():
    # episodes: writes 0-2 (done at 2), 3-6 (done at 6), 7-8 (running)
    buffer, _ = hand_made_buffer([3, 4, 2], capacity=16, last_running=True)
    out = relabel_all(buffer, "final")
    final = [2, 2, 2, 6, 6, 6, 6, 8, 8]
    expected_goal = torch.tensor([achieved(w) for w in final])
    assert torch.equal(out["observation"][:, -GOAL:], expected_goal)
    assert torch.equal(out["next", "observation"][:, -GOAL:], expected_goal)
    assert torch.equal(out["observation"][:, 0], torch.arange(9.0))  # the rest unchanged
    # reward: -|achieved(w) - achieved(final)|_1 = -2 |w - final|
    expected_reward = torch.tensor([[-2.0 * abs(w - f)] for w, f in zip(range(9), final)])
    assert torch.equal(out["next", "reward"], expected_reward)


def test_an_episode_ends_where_the_next_one_starts_without_a_done_flag():
    buffer, _ = hand_made_buffer([3, 4], capacity=16, unmarked=(0,))
    out = relabel_all(buffer, "final")
    assert out["observation"][:, -GOAL].tolist() == [2, 2, 2, 6, 6, 6, 6]


def reference_goals(episodes, slots_writes, draws, strategy, writes, capacity):
    """The goal write of each slot, drawn as the relabeller documents, in plain Python."""
    goals = []
    for write, u in zip(slots_writes, draws[1]):
        episode = [w for w in episodes[write] if writes - capacity <= w < writes]
        candidates = {
            "future": [w for w in episode if w >= write],
            "final": [max(episode)],
            "episode": episode,
        }[strategy]
        goals.append(candidates[int((u * len(candidates)).item())])
    return goals


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
@pytest.mark.parametrize("wrapped", [False, True])
def test_strategies_match_reference(strategy, wrapped):
    lengths = [3, 5, 1, 4, 2]  # 15 writes; capacity 11 overwrites writes 0-3
    capacity = 11 if wrapped else 32
    buffer, episodes = hand_made_buffer(lengths, capacity, last_running=True)
    writes = buffer.write_count
    relabeller = HindsightRelabeller(reward_fn, GOAL, max_episode_steps=5, strategy=strategy)
    batch, index = every_slot(buffer)
    slot_writes = [int(w) for w in batch["observation"][:, 0]]
    draws = torch.rand(2, len(index), generator=torch.Generator().manual_seed(3))
    out = relabeller.relabel(batch, buffer, torch.Generator().manual_seed(3))
    goals = reference_goals(episodes, slot_writes, draws, strategy, writes, capacity)
    relabelled = draws[0] < 0.8
    assert relabelled.any() and not relabelled.all()
    for row, (write, goal) in enumerate(zip(slot_writes, goals)):
        goal_value = torch.tensor(achieved(goal) if relabelled[row] else DESIRED)
        assert torch.equal(out["observation"][row, -GOAL:], goal_value), (row, write, goal)
        assert torch.equal(out["next", "observation"][row, -GOAL:], goal_value)
        expected = reward_fn(torch.tensor(achieved(write)), goal_value)
        assert torch.equal(out["next", "reward"][row], expected)


def lane_step_counts(lengths: list[int], capacity: int) -> tuple[torch.Tensor, int]:
    """The ``step_count`` ``[capacity]`` storage of one env writing consecutive episodes of
    ``lengths`` (slot ``w % capacity`` holds write ``w``), and its write count."""
    steps = [step for length in lengths for step in range(length)]
    storage = torch.zeros(capacity, dtype=torch.long)
    for write, step in enumerate(steps):
        storage[write % capacity] = step
    return storage, len(steps)


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
@pytest.mark.parametrize("capacity", [8, 32])  # 8: every lane wraps
def test_interleaved_envs_find_the_goals_of_each_env_alone(strategy, capacity):
    """Two envs' transitions interleaved (env.num_envs = 2: env j's write w in slot
    2 (w % C) + j) give, slot for slot, the goals each env's own storage gives."""
    lanes = [lane_step_counts([3, 5, 4], capacity), lane_step_counts([6, 1, 2, 3], capacity)]
    writes = lanes[0][1]
    assert lanes[1][1] == writes  # both envs step together
    interleaved = torch.stack([lanes[0][0], lanes[1][0]], dim=1).reshape(-1)
    uniform = torch.rand(2 * capacity, generator=torch.Generator().manual_seed(1))
    horizon = 6
    index = torch.arange(2 * capacity)
    together = goal_sources(interleaved, index, torch.tensor(2 * writes), uniform,
                            2 * capacity, horizon, strategy, stride=2)  # fmt: skip
    for lane, (step_count, _) in enumerate(lanes):
        alone = goal_sources(step_count, torch.arange(capacity), torch.tensor(writes),
                             uniform[lane::2], capacity, horizon, strategy)  # fmt: skip
        assert torch.equal(together[lane::2], 2 * alone + lane), lane


def reached_fn(achieved_goal, desired_goal):
    return reward_fn(achieved_goal, desired_goal) == 0


@pytest.mark.parametrize("terminated_fn", [None, reached_fn])
@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
def test_compiled_relabelling_equals_eager(strategy, terminated_fn):
    buffer, _ = hand_made_buffer([3, 5, 1, 4, 2], 11, last_running=True)
    batch, _ = every_slot(buffer)
    outs = []
    for compile in (False, True):
        relabeller = HindsightRelabeller(
            reward_fn, GOAL, max_episode_steps=5, strategy=strategy,
            terminated_fn=terminated_fn, compile=compile,
        )  # fmt: skip
        outs.append(relabeller.relabel(batch.clone(), buffer, torch.Generator().manual_seed(3)))
    assert (outs[0] == outs[1]).all()


def test_future_goals_stay_in_the_episode_and_ahead():
    buffer, episodes = hand_made_buffer([3, 4, 2], capacity=16, last_running=True)
    for seed in range(20):
        out = relabel_all(buffer, "future", seed)
        goals = out["observation"][:, -GOAL]
        for write, goal in enumerate(goals.long().tolist()):
            assert write <= goal <= max(episodes[write])


def test_terminated_recomputed_for_relabelled_goals():
    buffer, _ = hand_made_buffer([3, 4], capacity=16)
    relabeller = HindsightRelabeller(
        reward_fn, GOAL, 5, strategy="final", n_sampled_goal=10**9,
        terminated_fn=lambda achieved, desired: reward_fn(achieved, desired) == 0,
    )  # fmt: skip
    out = relabeller.relabel(every_slot(buffer)[0], buffer, torch.Generator().manual_seed(0))
    reached = [False, False, True, False, False, False, True]  # the final goals' own steps
    assert out["next", "terminated"].flatten().tolist() == reached
    assert out["next", "done"].flatten().tolist() == reached  # truncated there too


def test_her_ratio_and_draws_from_the_generator():
    relabeller = HindsightRelabeller(reward_fn, GOAL, max_episode_steps=5)
    assert relabeller.her_ratio == pytest.approx(0.8)
    buffer, _ = hand_made_buffer([3, 4, 2], capacity=16)
    state = torch.random.get_rng_state()
    first = relabeller.relabel(every_slot(buffer)[0], buffer, torch.Generator().manual_seed(1))
    again = relabeller.relabel(every_slot(buffer)[0], buffer, torch.Generator().manual_seed(1))
    assert torch.equal(torch.random.get_rng_state(), state)  # the global RNG is untouched
    assert (first == again).all()


def test_sample_relabels_a_buffer_batch():
    buffer, _ = hand_made_buffer([3, 4, 2], capacity=16)
    relabeller = HindsightRelabeller(reward_fn, GOAL, max_episode_steps=5, strategy="final")
    batch = relabeller.sample(buffer, torch.Generator().manual_seed(0))
    assert batch.batch_size == torch.Size([4]) and batch["observation"].shape == (4, 3)


def reached(achieved_goal, desired_goal):
    return reward_fn(achieved_goal, desired_goal) > -3


@pytest.mark.parametrize(
    "strategy, terminates, normalize, envs, compile",
    [("future", False, False, 1, False), ("final", True, True, 1, False),
     ("episode", True, False, 2, False), ("future", False, True, 2, False),
     ("future", True, True, 1, True)],
)  # fmt: skip
def test_sampling_from_the_loops_buffer_in_one_call_is_the_three_steps(
    strategy, terminates, normalize, envs, compile
):
    """``sample`` from a ``UniformReplayBuffer`` (one gather-relabel-normalise call, here
    compiled or not) gives the batch that ``buffer.sample()``, ``relabel`` (eager) and
    ``normalize_batch`` give, bit for bit and key for key, from the same draws."""
    options = {"max_episode_steps": 5, "strategy": strategy, "num_envs": envs,
               "terminated_fn": reached if terminates else None}  # fmt: skip
    fused, steps = (HindsightRelabeller(reward_fn, GOAL, compile=flag, **options)
                    for flag in (compile, False))  # fmt: skip
    normalizer = None
    if normalize:
        normalizer = RunningNormalizer(3)
        normalizer.update(torch.randn(20, 3, generator=torch.Generator().manual_seed(1)) * 9)
    generator = torch.Generator().manual_seed(2)
    buffer, _ = hand_made_buffer([3, 5, 1, 4, 2, 3], capacity=14, last_running=True,
                                 generator=generator)  # fmt: skip
    for _ in range(3):
        state = generator.get_state()
        batch = fused.sample(buffer, generator, normalizer)
        after = generator.get_state()
        generator.set_state(state)
        expected = steps.relabel(buffer.sample(), buffer, generator)
        if normalizer is not None:
            normalizer.normalize_batch(expected)
        assert torch.equal(generator.get_state(), after)  # the same draws
        assert list(batch.keys(True, True)) == list(expected.keys(True, True))
        for key, value in expected.items(True, True):
            assert torch.equal(batch.get(key), value), key


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"strategy": "random"}, "strategy must be one of future, final, episode, got 'random'"),
        ({"n_sampled_goal": 0}, "n_sampled_goal must be >= 1, got 0"),
        ({"max_episode_steps": 0}, "max_episode_steps must be >= 1, got 0"),
    ],
)
def test_bad_relabeller_arguments(kwargs, message):
    arguments = {"reward_fn": reward_fn, "goal_dim": GOAL, "max_episode_steps": 5} | kwargs
    with pytest.raises(ValueError) as error:
        HindsightRelabeller(**arguments)
    assert str(error.value) == message


def test_success_at_the_episodes_last_step():
    # reached at step 2 and left: not a success; reached at the end: a success
    left = torch.tensor([False, False, True, False])
    reached = torch.tensor([[False], [True], [False], [True]])
    assert episode_success(left).tolist() == [False]
    assert episode_success(reached).tolist() == [True]
    flags = torch.cat([left, reached.flatten(), torch.tensor([True])])  # + unfinished
    done = torch.tensor([False, False, False, True] * 2 + [False])
    assert episode_success(flags, done).tolist() == [False, True]
    assert success_rate(flags, done) == 0.5
    with pytest.raises(ValueError, match="at least one step"):
        episode_success(torch.zeros(0, dtype=torch.bool))


def test_normalizer_matches_sb3_and_restores_exactly():
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    generator = torch.Generator().manual_seed(0)
    batches = [torch.randn(n, 4, generator=generator) * 3 + 1 for n in (1, 7, 1, 20)]
    normalizer, reference = RunningNormalizer(4), RunningMeanStd(shape=(4,))
    for batch in batches:
        normalizer.update(batch)
        reference.update(batch.double().numpy())
    torch.testing.assert_close(normalizer.mean, torch.from_numpy(reference.mean))
    torch.testing.assert_close(normalizer.var, torch.from_numpy(reference.var))
    assert normalizer.count.item() == pytest.approx(reference.count)
    restored = RunningNormalizer(4)
    probe = torch.randn(5, 4, generator=generator) * 100
    assert torch.equal(restored(probe), probe.clamp(-10, 10))  # initial: mean 0, std 1
    restored.load_state_dict(normalizer.state_dict())
    for name, buffer in normalizer.state_dict().items():
        assert torch.equal(restored.state_dict()[name], buffer), name
    assert torch.equal(restored(probe), normalizer(probe))  # the loaded statistics
    assert restored(probe).abs().max() == 10.0  # clipped
    normalizer.update(batches[1])
    restored.update(batches[1])
    assert torch.equal(restored.mean, normalizer.mean) and torch.equal(restored.var, normalizer.var)
    # the statistics of the moment, in the input's dtype, after each update
    std = (restored.var + restored.eps).sqrt()
    for dtype in (torch.float32, torch.float64):
        expected = ((probe.to(dtype) - restored.mean.to(dtype)) / std.to(dtype)).clamp(-10, 10)
        assert torch.equal(restored(probe.to(dtype)), expected), dtype


def test_normalizer_is_frozen_where_not_updated():
    normalizer = RunningNormalizer(3)
    normalizer.update(torch.randn(10, 3))
    before = {k: v.clone() for k, v in normalizer.state_dict().items()}
    td = TensorDict({"observation": torch.randn(4, 3)}, batch_size=[4])
    normalizer.as_module()(td.clone())
    normalizer.normalize_batch(td.clone().set(("next", "observation"), torch.randn(4, 3)))
    norm = normalizer.to_observation_norm()
    torch.testing.assert_close(norm(td.clone())["observation"], normalizer(td["observation"]))
    for name, value in normalizer.state_dict().items():
        assert torch.equal(value, before[name]), name


needs_panda = pytest.mark.skipif(
    importlib.util.find_spec("panda_gym") is None,
    reason="panda-gym is not installed (pip install tqc-rl[robotics])",
)


needs_robotics = pytest.mark.skipif(
    importlib.util.find_spec("gymnasium_robotics") is None,
    reason="gymnasium-robotics is not installed (pip install tqc-rl[robotics])",
)


@needs_robotics
@pytest.mark.parametrize("env_id, sparse", [("FetchReach-v4", True), ("FetchReachDense-v4", False)])
def test_fetch_rewards_on_device_equal_compute_reward(env_id: str, sparse: bool):
    from tqc_rl.goals import goal_reward_fn, goal_terminated_fn, make_goal_env
    from tqc_rl.goals.env import _sparse_reward_threshold, env_reward_fn

    env = make_goal_env(env_id, seed=0)
    try:
        # the sparse task gets the on-device threshold reward, the dense one its own
        assert _sparse_reward_threshold(env) == (0.05 if sparse else None)
        assert goal_terminated_fn(env) is None  # the Fetch tasks never terminate
        torch.manual_seed(0)
        rollout = env.rollout(100, break_when_any_done=False)
        achieved, desired = rollout["next", "achieved_goal"], rollout["next", "desired_goal"]
        # (a dense reward is the env's, computed there from its float64 goals)
        reward = goal_reward_fn(env)(achieved, desired)
        torch.testing.assert_close(
            reward, rollout["next", "reward"], rtol=0, atol=0 if sparse else 1e-6
        )
        if sparse:  # the on-device reward equals the env's compute_reward on other goals
            goals = desired[torch.randperm(100, generator=torch.Generator().manual_seed(0))]
            goals[:10] = achieved[:10] + 0.02  # within the 0.05 threshold
            goals[10:20] = achieved[10:20] + 0.03  # beyond it (0.052)
            rewards = goal_reward_fn(env)(achieved, goals)
            assert torch.equal(rewards, env_reward_fn(env)(achieved, goals))
            assert (rewards[:10] == 0).all() and (rewards[10:20] == -1).all()
    finally:
        env.close()


@needs_panda
def test_goal_env_on_panda_reach():
    from tensordict.nn import TensorDictSequential

    from tqc_rl import make_actor
    from tqc_rl.goals import (
        evaluate_success,
        goal_dim,
        goal_reward_fn,
        goal_terminated_fn,
        make_goal_env,
        max_episode_steps,
    )
    from tqc_rl.goals.env import env_reward_fn

    env = make_goal_env("PandaReach-v3", seed=0)
    try:
        assert env.observation_spec["observation"].shape == (9,)
        assert goal_dim(env) == 3 and max_episode_steps(env) == 50
        assert env.action_spec.space.low.eq(-1).all() and env.action_spec.space.high.eq(1).all()
        torch.manual_seed(0)
        rollout = env.rollout(200, break_when_any_done=False)  # episodes, auto-reset
        observation, success = rollout["next", "observation"], rollout["next", "is_success"]
        assert torch.equal(observation[:, 6:], rollout["next", "desired_goal"])
        assert success.dtype == torch.bool and success.shape == (200, 1)
        # panda-gym 3 terminates an episode once its goal is reached, else truncates at 50
        assert torch.equal(rollout["next", "terminated"], success)
        truncated = rollout["next", "truncated"] & ~success
        assert torch.equal(truncated, rollout["next", "step_count"] == 50)
        achieved, desired = rollout["next", "achieved_goal"], rollout["next", "desired_goal"]
        assert torch.equal(env_reward_fn(env)(achieved, desired), rollout["next", "reward"])
        # the on-device threshold reward equals the env's compute_reward on other goals too
        goals = desired[torch.randperm(200, generator=torch.Generator().manual_seed(0))]
        goals[:10] = achieved[:10] + 0.02  # within the 0.05 threshold
        rewards = goal_reward_fn(env)(achieved, goals)
        assert torch.equal(rewards, env_reward_fn(env)(achieved, goals))
        assert (rewards[:10] == 0).all() and (rewards[10:] == -1).any()
        reached = goal_terminated_fn(env)(achieved, goals)
        assert torch.equal(reached, rewards == 0)
        actor = make_actor(9, env.action_spec, num_cells=(8,))
        policy = TensorDictSequential(RunningNormalizer(9).as_module(), actor)
        flags = evaluate_success(env, policy, 2, torch.device("cpu"))
        assert flags.dtype == torch.bool and flags.shape == (2,)
    finally:
        env.close()


def test_make_goal_env_refuses_a_non_goal_env():
    from tqc_rl.goals import make_goal_env

    with pytest.raises(ValueError) as error:
        make_goal_env("Pendulum-v1", seed=0)
    assert str(error.value) == (
        "env.id: 'Pendulum-v1' is not a goal env (its observation is not a Dict with "
        "observation, achieved_goal, desired_goal)"
    )
