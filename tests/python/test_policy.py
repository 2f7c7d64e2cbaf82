# lvla.Policy and lvla.Normalizer: loading checkpoints, action chunks (bit for bit the C++ ones),
# batched sampling, adapters, the normalisers, bad inputs; and help() text on every entry point.
import inspect
import os
import subprocess

import numpy as np
import pytest

import lvla
from lvla import sim

INSTRUCTION = "put the red cube in the basket"


def pattern_inputs(policy):
    n = policy.cameras * policy.image_size * policy.image_size * 3
    image = ((np.arange(n, dtype=np.int64) * 37 + 11) % 256).astype(np.uint8)
    image = image.reshape(policy.cameras, policy.image_size, policy.image_size, 3)
    state = np.array([0.1 * (i + 1) - 0.5 for i in range(policy.state_dim)], dtype=np.float32)
    return image, state


def env_observation(policy):
    with sim.Env("pick_up_red_cube", image_size=policy.image_size, state_layout=policy.state_layout) as env:
        obs, _ = env.reset(seed=7)
        return obs, env.instruction


def bits(a):
    return np.ascontiguousarray(a, dtype=np.float32).view(np.uint32)


def test_checkpoint_properties(policy, backbone_path):
    assert (policy.image_size, policy.cameras, policy.state_dim, policy.action_dim) == (64, 1, 16, 7)
    assert policy.state_layout == "pose" and policy.adapter_kind == "none"
    assert policy.config["horizon"] == policy.horizon and policy.config["width"] > 0
    meta = policy.metadata
    assert meta["lvla.format"] == "lvla.policy" and "lvla.normalizers" in meta
    assert "red" in policy.vocabulary and policy.path == backbone_path
    ids = policy.encode_text(INSTRUCTION)
    assert len(ids["ids"]) == len(ids["valid"]) == policy.config["max_text_tokens"] and sum(ids["valid"]) == len(INSTRUCTION.split())
    assert "Policy('" in repr(policy)


def test_act_shapes_and_seeds(policy):
    image, state = pattern_inputs(policy)
    a = policy.act(image[0], INSTRUCTION, state, rng=1)
    assert a.shape == (policy.horizon, 7) and a.dtype == np.float32 and np.isfinite(a).all()
    assert a.base is not None  # the library's buffer, handed over
    np.testing.assert_array_equal(a, policy.act(image, INSTRUCTION, state, rng=1))  # (1, S, S, 3) too
    assert not np.array_equal(a, policy.act(image[0], INSTRUCTION, state, rng=2))
    # an Rng continues across calls: its second chunk is not its first, and a fresh Rng repeats it
    r = lvla.Rng(1)
    first, second = policy.act(image[0], INSTRUCTION, state, rng=r), policy.act(image[0], INSTRUCTION, state, rng=r)
    np.testing.assert_array_equal(first, a)
    assert not np.array_equal(first, second)
    r2 = lvla.Rng(1)
    policy.act(image[0], INSTRUCTION, state, rng=r2)
    np.testing.assert_array_equal(policy.act(image[0], INSTRUCTION, state, rng=r2), second)
    # plain sequences are accepted for the state (converted to float32)
    np.testing.assert_array_equal(policy.act(image[0], INSTRUCTION, state.tolist(), rng=1), a)


def test_policy_sampler_is_seeded(backbone_path):
    p1, p2 = lvla.Policy(backbone_path, seed=4), lvla.Policy(backbone_path, seed=4)
    image, state = pattern_inputs(p1)
    np.testing.assert_array_equal(p1.act(image, INSTRUCTION, state), p2.act(image, INSTRUCTION, state))
    np.testing.assert_array_equal(p1.act(image, INSTRUCTION, state), p2.act(image, INSTRUCTION, state))


def test_chunks_equal_the_cpp_ones_bit_for_bit(policy, backbone_path):
    ref = os.environ.get("LVLA_CHUNK_REF")
    if not ref:
        pytest.fail("LVLA_CHUNK_REF is not set: run the tests through ctest (it points it at policy_chunk_ref)")
    out = subprocess.run([ref, backbone_path], check=True, capture_output=True, text=True).stdout
    cpp = {}
    for line in out.splitlines():
        name, rows, cols, *words = line.split()
        cpp[name] = np.array([int(w, 16) for w in words], dtype=np.uint32).reshape(int(rows), int(cols))
    assert set(cpp) == {"pattern", "env", "batch0", "batch1"}
    image, state = pattern_inputs(policy)
    obs, instruction = env_observation(policy)
    np.testing.assert_array_equal(bits(policy.act(image, INSTRUCTION, state, rng=lvla.Rng(123))), cpp["pattern"])
    np.testing.assert_array_equal(bits(policy.act(obs["agentview_rgb"], instruction, obs["state"], rng=5)), cpp["env"])
    batch = policy.act_batch(np.stack([image[0], obs["agentview_rgb"]]), [INSTRUCTION, instruction],
                             np.stack([state, obs["state"]]), rngs=[123, lvla.Rng(5)])
    np.testing.assert_array_equal(bits(batch[0]), cpp["batch0"])
    np.testing.assert_array_equal(bits(batch[1]), cpp["batch1"])


def test_act_batch(policy):
    image, state = pattern_inputs(policy)
    images = np.stack([image[0], image[0][::-1].copy(), 255 - image[0]])
    states = np.stack([state, -state, state * 2])
    out = policy.act_batch(images, INSTRUCTION, states, rngs=[1, 2, 3])
    assert out.shape == (3, policy.horizon, 7) and out.dtype == np.float32
    for i in range(3):
        np.testing.assert_array_equal(out[i], policy.act(images[i], INSTRUCTION, states[i], rng=i + 1))
    five_d = policy.act_batch(images[:, None], [INSTRUCTION] * 3, states, rngs=[1, 2, 3])
    np.testing.assert_array_equal(five_d, out)
    with pytest.raises(lvla.Error, match="2 generators for 3 observations"):
        policy.act_batch(images, INSTRUCTION, states, rngs=[1, 2])
    with pytest.raises(lvla.Error, match="2 instructions for 3 observations"):
        policy.act_batch(images, [INSTRUCTION] * 2, states)
    with pytest.raises(lvla.Error, match=r"states: expected shape \(3, 16\), got \(2, 16\)"):
        policy.act_batch(images, INSTRUCTION, states[:2])
    with pytest.raises(lvla.Error, match="no observations"):
        policy.act_batch(images[:0], INSTRUCTION, states[:0])


def test_act_bad_inputs(policy):
    image, state = pattern_inputs(policy)
    img = image[0]
    with pytest.raises(lvla.Error, match="images: expected a uint8 array, got dtype float32"):
        policy.act(img.astype(np.float32), INSTRUCTION, state)
    with pytest.raises(lvla.Error, match=r"images: expected shape \(1, 64, 64, 3\), got \(1, 32, 32, 3\)"):
        policy.act(np.zeros((1, 32, 32, 3), np.uint8), INSTRUCTION, state)
    with pytest.raises(lvla.Error, match="not C-contiguous"):
        policy.act(np.zeros((64, 128, 3), np.uint8)[:, ::2], INSTRUCTION, state)
    with pytest.raises(lvla.Error, match="not C-contiguous"):
        policy.act(np.ascontiguousarray(img.transpose(1, 0, 2)).transpose(1, 0, 2), INSTRUCTION, state)
    with pytest.raises(lvla.Error, match="state: expected a float32 array, got dtype float64"):
        policy.act(img, INSTRUCTION, state.astype(np.float64))
    with pytest.raises(lvla.Error, match=r"state: expected shape \(16,\), got \(2,\)"):
        policy.act(img, INSTRUCTION, state[:2])
    with pytest.raises(lvla.Error, match="expected a NumPy uint8 array"):
        policy.act(img.tolist(), INSTRUCTION, state)
    with pytest.raises(lvla.Error, match="rng must be an lvla.Rng or an int seed"):
        policy.act(img, INSTRUCTION, state, rng="seven")
    with pytest.raises(lvla.Error, match="seed must be >= 0"):
        policy.act(img, INSTRUCTION, state, rng=-1)
    with pytest.raises(lvla.Error, match="< 2\\*\\*64"):
        policy.act(img, INSTRUCTION, state, rng=2 ** 64)


def test_missing_and_corrupt_checkpoints(tmp_path, corrupt_file):
    with pytest.raises(lvla.Error, match="nothing_here.safetensors"):
        lvla.Policy(str(tmp_path / "nothing_here.safetensors"))
    with pytest.raises(lvla.Error, match="corrupt.bin"):
        lvla.Policy(corrupt_file)
    truncated = tmp_path / "truncated.safetensors"
    data = open(os.environ.get("LVLA_DATA_DIR", "data") + "/backbone.safetensors", "rb").read()
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(lvla.Error, match="truncated.safetensors"):
        lvla.Policy(str(truncated))


def test_sampler_settings(policy):
    steps = policy.inference_steps
    try:
        policy.inference_steps = 3
        assert policy.inference_steps == 3
        with pytest.raises(lvla.Error, match="at least 1"):
            policy.inference_steps = 0
        with pytest.raises(lvla.Error, match="0 <= t <= 10"):
            policy.sampling_temperature = 11
        image, state = pattern_inputs(policy)
        policy.sampling_temperature = 0.0
        np.testing.assert_array_equal(policy.act(image, INSTRUCTION, state, rng=1),
                                      policy.act(image, INSTRUCTION, state, rng=2))  # flow matching from the mean
    finally:
        policy.inference_steps = steps
        policy.sampling_temperature = 1.0


def test_normalizers(policy):
    sn, an = policy.state_normalizer, policy.action_normalizer
    assert (sn.kind, sn.dim, an.kind, an.dim) == ("zscore", 16, "quantile", 7)
    assert sn.offset.shape == (16,) and (sn.scale > 0).all()
    x = np.linspace(-1, 1, 32).reshape(2, 16)
    z = sn.normalize(x)
    np.testing.assert_allclose(z, (x - sn.offset) / sn.scale, rtol=1e-12)
    np.testing.assert_allclose(sn.unnormalize(z), x, rtol=1e-12, atol=1e-12)
    z32 = sn.normalize(x[0].astype(np.float32))
    assert z32.dtype == np.float32 and z32.shape == (16,)
    back = lvla.Normalizer.from_dict(sn.to_dict())
    np.testing.assert_array_equal(back.normalize(x), z)
    fitted = lvla.Normalizer.fit("zscore", np.array([[0.0, 1.0], [2.0, 1.0]]))
    np.testing.assert_array_equal(fitted.offset, [1.0, 1.0])
    np.testing.assert_array_equal(fitted.scale, [1.0, 1.0])  # the constant feature is not scaled up
    np.testing.assert_array_equal(lvla.Normalizer(3).normalize(np.ones(3)), np.ones(3))
    with pytest.raises(lvla.Error, match=r"expected shape \(n, 16\), got \(2, 3\)"):
        sn.normalize(np.zeros((2, 3)))
    with pytest.raises(lvla.Error, match="unknown normalization"):
        lvla.Normalizer.fit("minmax", np.zeros((2, 2)))
    with pytest.raises(lvla.Error, match="scales must be in"):
        lvla.Normalizer.from_dict({"kind": "zscore", "offset": [0.0], "scale": [0.0]})
    with pytest.raises(lvla.Error, match="expected 16 features, got 3"):
        policy.state_normalizer = lvla.Normalizer(3)


def test_adapters_round_trip(backbone_path, tmp_path, corrupt_file):
    with pytest.raises(lvla.Error, match="no adapters"):
        lvla.Policy(backbone_path).save_adapters(str(tmp_path / "none.safetensors"))
    p = lvla.Policy.from_backbone(backbone_path, adapter="lora", rank=4, seed=1)
    assert p.adapter_kind == "lora" and p.config["adapter"]["rank"] == 4
    tensors = p.adapter_tensors()
    names = sorted(tensors)
    assert names and all(n.endswith(".lora_A.weight") or n.endswith(".lora_B.weight") for n in names)
    rng = np.random.default_rng(0)
    for name, t in tensors.items():
        if name.endswith("lora_B.weight"):
            t[...] = rng.normal(0, 0.05, t.shape)  # the views write into the policy
    image, state = pattern_inputs(p)
    chunk = p.act(image, INSTRUCTION, state, rng=3)
    path = str(tmp_path / "adapter.safetensors")
    p.save_adapters(path)
    q = lvla.Policy.from_backbone(backbone_path, adapter="lora", rank=4, seed=2)
    assert not np.array_equal(q.act(image, INSTRUCTION, state, rng=3), chunk)
    q.load_adapters(path)
    np.testing.assert_array_equal(q.act(image, INSTRUCTION, state, rng=3), chunk)
    for name, t in q.adapter_tensors().items():
        np.testing.assert_array_equal(t, tensors[name])
    other = lvla.Policy.from_backbone(backbone_path, adapter="lora", rank=8)
    with pytest.raises(lvla.Error, match="rank"):
        other.load_adapters(path)
    with pytest.raises(lvla.Error, match="corrupt.bin"):
        other.load_adapters(corrupt_file)
    with pytest.raises(lvla.Error, match="adapter kind"):
        lvla.Policy.from_backbone(backbone_path, adapter="prefix_tuning")
    # a whole saved policy (with its adapters) loads back and samples the same chunks
    saved = str(tmp_path / "policy.safetensors")
    p.save(saved, {"note": "test"})
    r = lvla.Policy(saved)
    assert r.metadata["note"] == "test" and r.adapter_kind == "lora"
    np.testing.assert_array_equal(r.act(image, INSTRUCTION, state, rng=3), chunk)


def test_dual_lora_policy(backbone_path):
    p = lvla.Policy.from_backbone(backbone_path, adapter="dual_lora")
    names = p.adapter_tensors()
    assert any(".lora_A_short.weight" in n for n in names) and any(n.startswith("lora_gate.") for n in names)
    image, state = pattern_inputs(p)
    assert np.isfinite(p.act(image, INSTRUCTION, state, rng=0)).all()
    experts = lvla.Policy.from_backbone(backbone_path, adapter="experts")
    assert experts.adapter_kind == "experts" and any("experts." in n for n in experts.adapter_tensors())
    assert np.isfinite(experts.act(image, INSTRUCTION, state, rng=0)).all()


def doc_text(member):
    """The documentation of a binding, less pybind11's signature line."""
    doc = (getattr(member, "__doc__", None) or "").strip()
    if isinstance(member, property):
        return doc
    lines = doc.splitlines()
    if lines and "(" in lines[0] and "->" in lines[0]:
        lines = lines[1:]  # "name(self: X, ...) -> T" is generated, not written
    return "\n".join(lines).strip()


def test_every_binding_has_a_docstring():
    undocumented, seen = [], 0
    for mod in (lvla, lvla.sim, lvla.lora, lvla.lifelong):
        assert len(doc_text(mod)) > 40, mod.__name__
        for name, member in inspect.getmembers(mod):
            if name.startswith("_") or inspect.ismodule(member) or not callable(member):
                continue
            seen += 1
            if not doc_text(member):
                undocumented.append(f"{mod.__name__}.{name}")
            if not inspect.isclass(member) or member is lvla.Error:
                continue
            for mname, m in vars(member).items():
                if mname.startswith("_") and mname not in ("__init__", "__call__"):
                    continue
                seen += 1
                if not doc_text(m):
                    undocumented.append(f"{mod.__name__}.{name}.{mname}")
    assert seen > 100
    assert not undocumented, f"bindings without docstrings: {undocumented}"
    assert "Gymnasium" in sim.Env.__doc__ and "bit for bit" in lvla.Policy.act.__doc__


def test_the_gil_is_released_while_the_policy_samples(policy):
    from conftest import python_runs_during

    image, state = pattern_inputs(policy)
    images, states = np.repeat(image, 16, axis=0), np.repeat(state[None], 16, axis=0)
    assert python_runs_during(lambda: policy.act_batch(images, INSTRUCTION, states, rngs=list(range(16)))) > 1000
