# lvla.lifelong: methods, presets, the metrics of an accuracy matrix, and a tiny lifelong stream
# (its progress callback, its determinism across thread counts, its errors).
import math

import numpy as np
import pytest

import lvla
from lvla import lifelong


def test_methods_and_presets():
    names = lifelong.methods()
    assert {"lifelong_vla", "er", "sft", "joint", "atomic_vla"} <= set(names)
    er = lifelong.method_spec("er")
    assert (er["adapter"], er["replay"], er["distill"]) == ("lora", "raw", "none")
    lv = lifelong.method_spec("lifelong_vla")
    assert (lv["adapter"], lv["replay"], lv["distill"]) == ("dual_lora", "prefix", "on_replay")
    with pytest.raises(lvla.Error, match="unknown method 'magic'"):
        lifelong.method_spec("magic")
    assert lifelong.presets() == ["tiny", "small", "paper"]
    tiny = lifelong.preset("tiny")
    assert (tiny["demos_per_task"], tiny["steps_per_task"], tiny["eval_episodes"], tiny["batch"]) == (2, 5, 1, 4)
    with pytest.raises(lvla.Error, match="unknown preset 'huge'"):
        lifelong.preset("huge")


def test_metrics_of_a_matrix():
    nan = math.nan
    a = np.array([[0.8, nan, nan], [0.6, 0.9, nan], [0.4, 0.7, 1.0]])
    m = lifelong.metrics(a)
    assert m["SR"] == pytest.approx((0.4 + 0.7 + 1.0) / 3)
    # FOR_i = max over the stages l in [i, T-2] of a[l][i], minus a[T-1][i]
    np.testing.assert_allclose(m["FOR_i"], [0.8 - 0.4, 0.9 - 0.7])
    assert m["FOR"] == pytest.approx((0.4 + 0.2) / 2)
    np.testing.assert_allclose(m["ACC_t"], [0.8, 0.75, 0.7])
    np.testing.assert_allclose(m["final_success"], [0.4, 0.7, 1.0])
    # LIBERO's NBT_k = mean over the later stages of a[k][k] - a[tau][k]
    np.testing.assert_allclose(m["NBT_k"], [((0.8 - 0.6) + (0.8 - 0.4)) / 2, 0.9 - 0.7])
    for key in ("ACC", "FWT", "NBT", "AUC"):
        assert math.isfinite(m[key])
    off = lifelong.metrics(np.array([[nan, nan], [0.5, 1.0]]), offline=True)
    assert off["SR"] == pytest.approx(0.75)
    with pytest.raises(lvla.Error, match="must be square"):
        lifelong.metrics(np.zeros((2, 3)))
    with pytest.raises(lvla.Error, match="success rate in"):
        lifelong.metrics(np.array([[1.5]]))
    with pytest.raises(lvla.Error, match="float64"):
        lifelong.metrics(np.zeros((2, 2), np.float32))


@pytest.fixture(scope="module")
def tiny_runs(backbone_path):
    events = []
    runs = lifelong.run_stream(["lifelong_vla", "er"], preset="tiny", tasks=2, backbone=backbone_path,
                               progress=events.append, progress_every=2)
    return runs, events


def test_tiny_stream(tiny_runs):
    runs, events = tiny_runs
    assert [r["method"] for r in runs] == ["lifelong_vla", "er"]
    for r in runs:
        assert r["seed"] == 0 and r["order"] == lvla.sim.task_names()[:2]
        a = r["accuracy"]
        assert a.shape == (2, 2) and a.dtype == np.float64
        assert np.isnan(a[0, 1]) and all(0.0 <= a[t, i] <= 1.0 for t in range(2) for i in range(t + 1))
        m = r["metrics"]
        assert m["SR"] == pytest.approx(a[1].mean()) and m["FOR"] == pytest.approx(a[0, 0] - a[1, 0])
        assert set(m) >= {"SR", "FOR", "ACC_t", "FWT", "NBT", "AUC"} and m["ACC_t"].shape == (2,)
        assert len(r["final_outcomes"]) == 2 and all(set(o) <= {"0", "1"} for o in r["final_outcomes"])
        assert r["trainable_parameters"] > 0 and len(r["train_seconds"]) == 2
    assert len(runs[0]["gate_alpha"]) == 2 and len(runs[0]["gate_alpha"][1]) == 2  # the dual LoRA's gate
    assert runs[1]["gate_alpha"] == []
    # the gate during training: task 1 has no replay rows, task 2 has both kinds (as run.json's)
    cur, rep = zip(*runs[0]["gate_train_alpha"])
    assert all(0.0 <= a <= 1.0 for a in cur) and math.isnan(rep[0]) and 0.0 <= rep[1] <= 1.0
    assert runs[1]["gate_train_alpha"] == []
    kinds = [e["event"] for e in events]
    # each task's demonstrations are collected once and shared by both methods
    assert kinds.count("collect") == 2 and kinds.count("eval") == 4
    train = [e for e in events if e["event"] == "train"]
    assert [e["step"] for e in train[:3]] == [2, 4, 5] and train[0]["steps"] == 5
    assert all(math.isfinite(e["loss"]) for e in train)
    assert [len(e["success"]) for e in events if e["event"] == "eval"] == [1, 2, 1, 2]


def test_stream_is_deterministic_at_any_thread_count(tiny_runs, backbone_path):
    before = lvla.num_threads()
    lvla.set_num_threads(2)
    try:
        again = lifelong.run_stream("er", preset="tiny", tasks=2, backbone=backbone_path, seeds=[0])
    finally:
        lvla.set_num_threads(before)
    er = tiny_runs[0][1]
    np.testing.assert_array_equal(again[0]["accuracy"], er["accuracy"])
    assert again[0]["final_outcomes"] == er["final_outcomes"]


def test_progress_callback_can_stop_the_stream(backbone_path):
    class Stop(Exception):
        pass

    def stop(event):
        if event["event"] == "train":
            raise Stop(event["task"])

    with pytest.raises(Stop, match="put_red_cube_in_basket"):
        lifelong.run_stream("er", preset="tiny", tasks=1, backbone=backbone_path, progress=stop)


def test_stream_arguments(backbone_path, tmp_path):
    with pytest.raises(lvla.Error, match="unknown method"):
        lifelong.run_stream("nope", backbone=backbone_path)
    with pytest.raises(lvla.Error, match="missing.safetensors"):
        lifelong.run_stream("er", backbone=str(tmp_path / "missing.safetensors"))
    with pytest.raises(lvla.Error, match=r"tasks must be in \[1, 10\]"):
        lifelong.run_stream("er", tasks=0, backbone=backbone_path)
    with pytest.raises(lvla.Error, match="unknown sim task"):
        lifelong.run_stream("er", tasks=["open_drawer", "fly"], backbone=backbone_path)
    with pytest.raises(lvla.Error, match="order must be"):
        lifelong.run_stream("er", order="random", backbone=backbone_path)
    with pytest.raises(lvla.Error, match="give each seed once"):
        lifelong.run_stream("er", seeds=[1, 1], backbone=backbone_path)
    with pytest.raises(lvla.Error, match="progress must be"):
        lifelong.run_stream("er", progress="yes", backbone=backbone_path)
    with pytest.raises(lvla.Error, match="replan 9"):
        lifelong.run_stream("er", replan=9, backbone=backbone_path)
    with pytest.raises(lvla.Error, match="unknown preset"):
        lifelong.run_stream("er", preset="medium", backbone=backbone_path)


def test_the_gil_is_released_while_a_stream_runs(backbone_path):
    from conftest import python_runs_during

    # no progress callback: the whole stream is one GIL-free C++ call
    assert python_runs_during(lambda: lifelong.run_stream("er", preset="tiny", tasks=1, backbone=backbone_path,
                                                          steps=2, demos=1)) > 1000
