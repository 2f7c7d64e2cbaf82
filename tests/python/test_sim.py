# lvla.sim: the task registry, the Gymnasium-style environment, its spaces, the scripted expert and
# the LIBERO-layout demonstration files, with the errors of bad inputs.
import threading

import numpy as np
import pytest

import lvla
from lvla import sim


def test_suites_and_tasks():
    assert sim.suites() == ["lifelong", "pretrain"]
    lifelong, pretrain = sim.task_names("lifelong"), sim.task_names("pretrain")
    assert len(lifelong) == 10 and len(pretrain) == 10 and not set(lifelong) & set(pretrain)
    assert lifelong[0] == "put_red_cube_in_basket"
    assert sim.task_names() == lifelong
    every = sim.tasks()
    assert [t.name for t in every] == lifelong + pretrain
    assert [t.name for t in sim.tasks("pretrain")] == pretrain
    t = sim.Task("open_drawer")
    assert t == sim.Task(t.id) and t.suite == "lifelong"
    assert (t == 5) is False and (t != None) is True and t not in [1, "open_drawer"]  # another type: unequal, no error
    assert t.instruction == "open the drawer" and t.instruction_variant(0) == t.instruction
    assert len(t.paraphrases) >= 3 and t.instruction_variant(1) == t.paraphrases[0]
    assert t.max_steps == 90


def test_unknown_task_and_suite():
    with pytest.raises(lvla.Error, match="valid tasks: put_red_cube_in_basket"):
        sim.Task("fly_to_the_moon")
    with pytest.raises(lvla.Error, match=r"sim task id must be in \[0, 20\)"):
        sim.Task(20)
    with pytest.raises(lvla.Error, match="unknown task suite"):
        sim.task_names("bogus")
    with pytest.raises(lvla.Error, match="instruction variant"):
        sim.Task("open_drawer").instruction_variant(9)
    assert issubclass(lvla.Error, RuntimeError)


@pytest.fixture
def env():
    e = sim.Env("press_button", image_size=32)
    yield e
    e.close()


def test_reset_observation(env):
    obs, info = env.reset(seed=3)
    assert obs["agentview_rgb"].shape == (32, 32, 3) and obs["agentview_rgb"].dtype == np.uint8
    for key, n in [("joint_pos", 7), ("gripper", 2), ("ee_pos", 3), ("ee_quat", 4)]:
        assert obs[key].shape == (n,) and obs[key].dtype == np.float64
    assert obs["state"].shape == (16,) and obs["state"].dtype == np.float32
    np.testing.assert_array_equal(obs["state"][:7], obs["joint_pos"].astype(np.float32))
    assert info["success"] is False and info["step"] == 0 and info["seed"] == 3
    assert info["task"] == "press_button" and info["instruction"] == env.instruction
    # the image is the environment's buffer handed over, not a copy of it
    assert obs["agentview_rgb"].base is not None and obs["agentview_rgb"].flags.c_contiguous
    assert obs["agentview_rgb"].std() > 0


def test_same_seed_same_episode(env):
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["joint_pos"], c["joint_pos"])
    # seed None continues from the previous seed + 1
    d, info = env.reset()
    assert info["seed"] == 13
    e, _ = env.reset(seed=13)
    np.testing.assert_array_equal(d["agentview_rgb"], e["agentview_rgb"])


def test_reset_arguments(env):
    with pytest.raises(lvla.Error, match="seed must be"):
        env.reset(seed=-1)
    with pytest.raises(lvla.Error, match="seed must be"):
        env.reset(seed="0")
    with pytest.raises(lvla.Error, match="no reset options"):
        env.reset(seed=0, options={"layout": "wide"})
    env.reset(seed=0, options={})


def test_step(env):
    obs0, _ = env.reset(seed=0)
    out = env.step(np.zeros(7))
    assert len(out) == 5
    obs, reward, terminated, truncated, info = out
    assert reward == 0.0 and terminated is False and truncated is False
    assert info["step"] == 1 and env.steps == 1 and info["success"] is False
    assert obs["agentview_rgb"].shape == (32, 32, 3)
    # float32, float64 and plain sequences are all actions; the same actions give the same states
    a = np.array([0.2, 0, -0.1, 0, 0, 0, -1], dtype=np.float32)
    s1 = env.step(a)[0]["state"]
    env.reset(seed=0)
    env.step(np.zeros(7))
    s2 = env.step([0.2, 0, -0.1, 0, 0, 0, -1])[0]["state"]
    np.testing.assert_array_equal(s1, s2)


def test_step_bad_actions(env):
    with pytest.raises(lvla.Error, match="reset"):
        env.step(np.zeros(7))
    env.reset(seed=0)
    with pytest.raises(lvla.Error, match=r"expected shape \(7,\), got \(6,\)"):
        env.step(np.zeros(6))
    with pytest.raises(lvla.Error, match=r"expected shape \(7,\), got \(1, 7\)"):
        env.step(np.zeros((1, 7)))
    with pytest.raises(lvla.Error, match="expected a float64 array, got dtype int64"):
        env.step(np.zeros(7, dtype=np.int64))
    with pytest.raises(lvla.Error, match="not C-contiguous"):
        env.step(np.zeros(14)[::2])
    with pytest.raises(lvla.Error, match=r"action\[2\] is not finite"):
        env.step([0, 0, np.nan, 0, 0, 0, 0])
    with pytest.raises(lvla.Error, match="cannot read it"):
        env.step(["a"] * 7)
    assert env.steps == 0  # nothing was applied


def test_episode_end_and_truncation():
    with sim.Env("open_drawer", image_size=16, max_steps=2) as e:
        assert e.max_steps == 2
        e.reset(seed=0)
        assert e.step(np.zeros(7))[3] is False
        _, reward, terminated, truncated, info = e.step(np.zeros(7))
        assert (reward, terminated, truncated, info["success"]) == (0.0, False, True, False)
        with pytest.raises(lvla.Error, match="episode has ended"):
            e.step(np.zeros(7))
        e.reset(seed=1)
        e.step(np.zeros(7))
    assert e.closed


def test_closed_env():
    e = sim.Env("press_button", image_size=16)
    e.reset(seed=0)
    e.close()
    assert e.closed
    for call in (lambda: e.reset(seed=0), lambda: e.step(np.zeros(7)), e.render, e.get_state,
                 lambda: e.instruction, lambda: sim.Expert()(e), lambda: sim.collect_demo(e, 0)):
        with pytest.raises(lvla.Error, match="closed"):
            call()
    e.close()  # closing twice is harmless


def test_env_options():
    with pytest.raises(lvla.Error, match="layout spread"):
        sim.Env("press_button", layout="bogus")
    with pytest.raises(lvla.Error, match="image_size must be >= 1"):
        sim.Env("press_button", image_size=0)
    with pytest.raises(lvla.Error, match="instruction variant"):
        sim.Env("press_button", instruction_variant=9)
    with pytest.raises(lvla.Error, match="render_threads"):
        sim.Env("press_button", render_threads=0)
    with pytest.raises(lvla.Error, match="state layout"):
        sim.Env("press_button", state_layout="joints")
    e = sim.Env(sim.Task("press_button"), image_height=24, image_width=40, wrist_camera=True, depth=True,
                state_layout="gripper", instruction_variant=2, scenes="multi")
    obs, _ = e.reset(seed=0)
    assert obs["agentview_rgb"].shape == (24, 40, 3) and obs["wrist_rgb"].shape == (24, 40, 3)
    assert obs["agentview_depth"].shape == (24, 40) and obs["agentview_depth"].dtype == np.float32
    assert obs["state"].shape == (2,)
    assert e.instruction == sim.Task("press_button").paraphrases[1]
    assert set(obs) == set(e.observation_space)
    state_only = sim.Env("press_button", render=False)
    obs, _ = state_only.reset(seed=0)
    assert "agentview_rgb" not in obs and set(obs) == set(state_only.observation_space)


def test_spaces(env):
    obs, _ = env.reset(seed=4)
    space = env.observation_space
    assert set(space) == set(obs)
    for key, box in space.items():
        assert tuple(box.shape) == obs[key].shape, key
        assert box.dtype == obs[key].dtype, key
        assert box.contains(obs[key]), key
    assert space["agentview_rgb"].high.max() == 255 and space["gripper"].high[0] == pytest.approx(0.042)
    act = env.action_space
    assert tuple(act.shape) == (7,) and (act.low == -1).all() and (act.high == 1).all()
    a = act.sample(lvla.Rng(3))
    assert act.contains(a) and not act.contains(a.astype(np.float32)) and not act.contains(a * 5)
    np.testing.assert_array_equal(act.sample(3), act.sample(3))
    with pytest.raises(lvla.Error, match="unbounded"):
        space["ee_pos"].sample(0)
    assert env.render_mode == "rgb_array" and env.metadata["render_fps"] == 20
    env.step(a)


def test_render(env):
    with pytest.raises(lvla.Error, match="reset"):
        env.render()
    obs, _ = env.reset(seed=2)
    img = env.render()
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img, obs["agentview_rgb"])
    assert env.render(48, 64).shape == (48, 64, 3)
    with pytest.raises(lvla.Error, match="at most 4096"):
        env.render(5000, 10)


def test_get_set_state(env):
    obs0, _ = env.reset(seed=5)
    saved = env.get_state()
    assert saved.dtype == np.float64 and saved.shape == (env.state_size,)
    for _ in range(3):
        env.step(np.full(7, 0.5))
    assert not np.array_equal(env.get_state(), saved)
    obs = env.set_state(saved)
    np.testing.assert_array_equal(env.get_state(), saved)
    np.testing.assert_array_equal(obs["state"], obs0["state"])
    assert env.steps == 0
    with pytest.raises(lvla.Error, match=r"expected shape \("):
        env.set_state(saved[:-1])
    with pytest.raises(lvla.Error, match="float64"):
        env.set_state(saved.astype(np.float32))


def test_expert_solves_a_task():
    with sim.Env("press_button", image_size=16) as e:
        expert = sim.Expert()
        with pytest.raises(lvla.Error, match="reset"):
            expert(e)
        runs = []
        for _ in range(2):
            e.reset(seed=1)
            actions, done, success = [], False, False
            while not done:
                a = expert(e)
                assert a.shape == (7,) and a.dtype == np.float64
                actions.append(a)
                _, _, success, truncated, info = e.step(a)
                done = success or truncated
            runs.append(np.array(actions))
            assert success and info["success"] and expert.finished is False or success
        np.testing.assert_array_equal(runs[0], runs[1])
        assert isinstance(expert.phase, str) and expert.waypoint.shape == (3,)


def test_demos_round_trip(tmp_path):
    with sim.Env("press_button", image_size=16) as e:
        demo, ok = sim.collect_demo(e, 0)
        instruction = e.instruction
        assert ok
        with pytest.raises(lvla.Error, match="episode has ended"):
            e.step(np.zeros(7))
    n = demo["actions"].shape[0]
    assert demo["actions"].shape == (n, 7) and demo["obs"]["agentview_rgb"].shape == (n, 16, 16, 3)
    assert demo["obs"]["robot_state"].shape == (n, 16) and demo["dones"][-1] == 1 and demo["rewards"][-1] == 1
    path = str(tmp_path / "demos.hdf5")
    sim.write_demos(path, {"instruction": instruction, "demos": [demo, demo]})
    back = sim.read_demos(path)
    assert back["instruction"] == "press the button" and len(back["demos"]) == 2
    assert '"language_instruction"' in back["problem_info"]
    for d in back["demos"]:
        np.testing.assert_array_equal(d["actions"], demo["actions"])
        np.testing.assert_array_equal(d["states"], demo["states"])
        np.testing.assert_array_equal(d["rewards"], demo["rewards"])
        assert set(d["obs"]) == set(demo["obs"])
        for k in demo["obs"]:
            np.testing.assert_array_equal(d["obs"][k], demo["obs"][k])


def test_demo_errors(tmp_path, corrupt_file):
    with pytest.raises(lvla.Error, match="missing.hdf5"):
        sim.read_demos(str(tmp_path / "missing.hdf5"))
    with pytest.raises(lvla.Error, match="corrupt.bin"):
        sim.read_demos(corrupt_file)
    good = {"actions": np.zeros((3, 7)), "obs": {"joint_states": np.zeros((3, 7))}}
    path = str(tmp_path / "d.hdf5")
    sim.write_demos(path, {"instruction": "x", "demos": [good]})
    assert sim.read_demos(path)["demos"][0]["actions"].shape == (3, 7)
    with pytest.raises(lvla.Error, match=r"\['actions'\]: expected a float64 array, got dtype float32"):
        sim.write_demos(path, {"instruction": "x", "demos": [dict(good, actions=np.zeros((3, 7), np.float32))]})
    with pytest.raises(lvla.Error, match=r"expected shape \(n, 7\), got \(3, 6\)"):
        sim.write_demos(path, {"instruction": "x", "demos": [dict(good, actions=np.zeros((3, 6)))]})
    with pytest.raises(lvla.Error, match=r"joint_states.*expected shape \(3, n\), got \(2, 7\)"):
        sim.write_demos(path, {"instruction": "x", "demos": [dict(good, obs={"joint_states": np.zeros((2, 7))})]})
    with pytest.raises(lvla.Error, match="uint8"):
        sim.write_demos(path, {"instruction": "x", "demos": [dict(good, obs={"rgb": np.zeros((3, 4, 4, 3))})]})
    with pytest.raises(lvla.Error, match="missing key 'demos'"):
        sim.write_demos(path, {"instruction": "x"})
    with pytest.raises(lvla.Error, match="a demonstration is a dict"):
        sim.write_demos(path, {"instruction": "x", "demos": [1]})


def test_threads_share_nothing():
    # two environments stepped on two threads give what each gives alone; one environment used
    # from two threads at once is serialised, never corrupted
    def rollout(e, out):
        e.reset(seed=9)
        states = []
        for k in range(15):
            states.append(e.step(np.full(7, 0.3 * np.sin(k)))[0]["state"])
        out.append(np.array(states))

    alone = []
    rollout(sim.Env("open_drawer", image_size=16), alone)
    results = [[], []]
    threads = [threading.Thread(target=rollout, args=(sim.Env("open_drawer", image_size=16), results[i])) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        np.testing.assert_array_equal(r[0], alone[0])
    shared = sim.Env("open_drawer", image_size=16)
    shared.reset(seed=0)
    errors = []

    def hammer():
        try:
            for _ in range(20):
                shared.step(np.zeros(7))
        except lvla.Error as err:  # only "episode has ended" may happen
            errors.append(str(err))

    threads = [threading.Thread(target=hammer) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert shared.steps == 40 and not errors


def test_the_gil_is_released_while_the_simulator_runs():
    from conftest import python_runs_during

    with sim.Env("press_button", image_size=32) as e:
        # one C++ call of about 0.3 s: the main thread runs all along only if the GIL is free
        assert python_runs_during(lambda: sim.collect_demo(e, 0)) > 1000
