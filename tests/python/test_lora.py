# lvla.lora: an adapted linear layer (LoRA and the dual-timescale LoRA with its gate) against a
# NumPy reference of the paper's equations, forward and backward, the replay routing, and the
# PEFT-named adapter files.
import threading

import numpy as np
import pytest

import lvla
from lvla import lora

RNG = np.random.default_rng(7)


def randomize(layer, names, scale=0.3):
    p = layer.params()
    for n in names:
        p[n][...] = RNG.normal(0, scale, p[n].shape).astype(np.float32)
    return {k: v.astype(np.float64) for k, v in layer.params().items()}


def test_lora_forward_backward():
    layer = lora.AdaptedLinear(12, 10, rank=3, alpha=6.0, seed=1)
    assert (layer.kind, layer.rank, layer.in_features, layer.out_features) == ("lora", 3, 12, 10)
    assert layer.scale == pytest.approx(2.0)
    assert layer.tensor_names() == ["proj.weight", "proj.bias", "proj.lora_A.weight", "proj.lora_B.weight"]
    p = layer.params()
    assert p["proj.lora_A.weight"].shape == (3, 12) and p["proj.lora_B.weight"].shape == (10, 3)
    assert not p["proj.lora_B.weight"].any()  # PEFT's initialisation: B = 0
    x = RNG.normal(size=(5, 12)).astype(np.float32)
    W, b = p["proj.weight"].astype(np.float64), p["proj.bias"].astype(np.float64)
    np.testing.assert_allclose(layer.forward(x), x @ W.T + b, rtol=1e-5, atol=1e-5)  # a no-op at first
    q = randomize(layer, ["proj.lora_A.weight", "proj.lora_B.weight"])
    A, B, g = q["proj.lora_A.weight"], q["proj.lora_B.weight"], layer.scale
    x64 = x.astype(np.float64)
    y = layer.forward(x)
    assert y.dtype == np.float32 and y.shape == (5, 10)
    np.testing.assert_allclose(y, x64 @ W.T + b + g * (x64 @ A.T) @ B.T, rtol=1e-5, atol=1e-5)
    dy = RNG.normal(size=(5, 10)).astype(np.float32)
    layer.zero_grad()
    dx = layer.backward(dy)
    d64 = dy.astype(np.float64)
    np.testing.assert_allclose(dx, d64 @ (W + g * B @ A), rtol=1e-5, atol=1e-5)
    grads = layer.grads()
    np.testing.assert_allclose(grads["proj.lora_B.weight"], g * d64.T @ (x64 @ A.T), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(grads["proj.lora_A.weight"], g * (d64 @ B).T @ x64, rtol=1e-4, atol=1e-5)
    assert not grads["proj.weight"].any() and not grads["proj.bias"].any()  # W0 is frozen


def sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def dual_reference(q, x, c, tokens, g):
    h = np.tanh(c @ q["lora_gate.phi.weight"].T + q["lora_gate.phi.bias"])
    alpha = sigmoid(h @ q["lora_gate.weight"].T + q["lora_gate.bias"])[:, 0]
    a_rows = np.repeat(alpha, tokens)[:, None]
    sh = g * (x @ q["proj.lora_A_short.weight"].T) @ q["proj.lora_B_short.weight"].T
    lg = g * (x @ q["proj.lora_A_long.weight"].T) @ q["proj.lora_B_long.weight"].T
    y = x @ q["proj.weight"].T + q["proj.bias"] + (1 - a_rows) * sh + a_rows * lg
    return y, alpha, h, sh, lg


DUAL = ["proj.lora_A_short.weight", "proj.lora_B_short.weight", "proj.lora_A_long.weight",
        "proj.lora_B_long.weight", "lora_gate.phi.weight", "lora_gate.phi.bias", "lora_gate.weight", "lora_gate.bias"]


def test_dual_lora_forward_backward_and_gate():
    layer = lora.AdaptedLinear(8, 6, kind="dual_lora", rank=2, alpha=4.0, context_dim=5, gate_projection_dim=4, seed=3)
    assert set(layer.tensor_names()) == {"proj.weight", "proj.bias", *DUAL}
    c = RNG.normal(size=(3, 5)).astype(np.float32)
    np.testing.assert_allclose(layer.alpha(c), 0.5, rtol=1e-6)  # a fresh gate mixes by initial_alpha
    q = randomize(layer, DUAL)
    tokens = 2
    x = RNG.normal(size=(3 * tokens, 8)).astype(np.float32)
    x64, c64, g = x.astype(np.float64), c.astype(np.float64), layer.scale
    y_ref, alpha, h, sh, lg = dual_reference(q, x64, c64, tokens, g)
    np.testing.assert_allclose(layer.alpha(c)[:, 0], alpha, rtol=1e-5)
    np.testing.assert_allclose(layer.forward(x, c), y_ref, rtol=1e-4, atol=1e-5)
    # backward with a replay mask: sample 1 is a replay sample
    replay = np.array([0, 1, 0])
    layer.forward(x, c, replay)
    dy = RNG.normal(size=(3 * tokens, 6)).astype(np.float32)
    d64 = dy.astype(np.float64)
    layer.zero_grad()
    dx = layer.backward(dy)
    a_rows = np.repeat(alpha, tokens)[:, None]
    Wsh = g * q["proj.lora_B_short.weight"] @ q["proj.lora_A_short.weight"]
    Wlg = g * q["proj.lora_B_long.weight"] @ q["proj.lora_A_long.weight"]
    np.testing.assert_allclose(dx, d64 @ q["proj.weight"] + (1 - a_rows) * (d64 @ Wsh) + a_rows * (d64 @ Wlg),
                               rtol=1e-4, atol=1e-5)
    grads = layer.grads()
    rows_cur = np.repeat(replay == 0, tokens)
    rows_rep = ~rows_cur
    for path, rows, w in (("short", rows_cur, 1 - a_rows), ("long", rows_rep, a_rows)):
        A, B = q[f"proj.lora_A_{path}.weight"], q[f"proj.lora_B_{path}.weight"]
        dyw = (d64 * w) * rows[:, None]
        np.testing.assert_allclose(grads[f"proj.lora_B_{path}.weight"], g * dyw.T @ (x64 @ A.T), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(grads[f"proj.lora_A_{path}.weight"], g * (dyw @ B).T @ x64, rtol=1e-4, atol=1e-5)
    # the gate learns from every sample: dL/dalpha_b = sum over b's rows of dy . (long - short)
    dalpha = ((d64 * (lg - sh)).sum(axis=1)).reshape(3, tokens).sum(axis=1)
    dz = (dalpha * alpha * (1 - alpha))[:, None]
    np.testing.assert_allclose(grads["lora_gate.weight"], dz.T @ h, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(grads["lora_gate.bias"], dz.sum(axis=0), rtol=1e-4, atol=1e-6)
    dpre = (dz @ q["lora_gate.weight"]) * (1 - h ** 2)
    np.testing.assert_allclose(grads["lora_gate.phi.weight"], dpre.T @ c64, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(grads["lora_gate.phi.bias"], dpre.sum(axis=0), rtol=1e-4, atol=1e-6)
    assert not grads["proj.weight"].any()


def test_adapted_linear_bad_inputs():
    layer = lora.AdaptedLinear(4, 3, rank=2)
    with pytest.raises(lvla.Error, match="call forward"):
        layer.backward(np.zeros((2, 3), np.float32))
    with pytest.raises(lvla.Error, match="float32"):
        layer.forward(np.zeros((2, 4)))
    with pytest.raises(lvla.Error, match=r"expected shape \(n, 4\), got \(2, 5\)"):
        layer.forward(np.zeros((2, 5), np.float32))
    with pytest.raises(lvla.Error, match="not C-contiguous"):
        layer.forward(np.zeros((4, 2), np.float32).T)
    with pytest.raises(lvla.Error, match="for kind .dual_lora. only"):
        layer.forward(np.zeros((2, 4), np.float32), np.zeros((2, 3), np.float32))
    layer.forward(np.zeros((2, 4), np.float32))
    with pytest.raises(lvla.Error, match=r"dy: expected shape \(2, 3\)"):
        layer.backward(np.zeros((3, 3), np.float32))
    with pytest.raises(lvla.Error, match="only kind 'dual_lora' has a gate"):
        layer.alpha(np.zeros((1, 3), np.float32))
    with pytest.raises(lvla.Error, match="rank must be <="):
        lora.AdaptedLinear(4, 3, rank=4)
    with pytest.raises(lvla.Error, match="kind must be"):
        lora.AdaptedLinear(4, 3, kind="experts")
    with pytest.raises(lvla.Error, match="context_dim > 0"):
        lora.AdaptedLinear(4, 3, kind="dual_lora")
    dual = lora.AdaptedLinear(4, 3, kind="dual_lora", rank=1, context_dim=2)
    with pytest.raises(lvla.Error, match="needs context"):
        dual.forward(np.zeros((2, 4), np.float32))
    with pytest.raises(lvla.Error, match="not a multiple"):
        dual.forward(np.zeros((3, 4), np.float32), np.zeros((2, 2), np.float32))
    with pytest.raises(lvla.Error, match="0 \\(current\\) or 1 \\(replay\\)"):
        dual.forward(np.zeros((2, 4), np.float32), np.zeros((2, 2), np.float32), [0, 2])
    with pytest.raises(lvla.Error, match=r"replay must have shape \(2,\)"):
        dual.forward(np.zeros((2, 4), np.float32), np.zeros((2, 2), np.float32), [0])


def test_peft_files(tmp_path, corrupt_file):
    layer = lora.AdaptedLinear(6, 5, rank=2, alpha=8.0, name="model.layers.0.self_attn.q_proj")
    q = randomize(layer, ["model.layers.0.self_attn.q_proj.lora_A.weight", "model.layers.0.self_attn.q_proj.lora_B.weight"])
    path = str(tmp_path / "adapter_model.safetensors")
    layer.save(path)
    tensors, meta = lora.read_adapter_file(path)
    assert sorted(tensors) == ["model.layers.0.self_attn.q_proj.lora_A.weight",
                               "model.layers.0.self_attn.q_proj.lora_B.weight"]  # PEFT's names, no W0
    assert meta["format"] == "pt" and meta["lvla.adapter_kind"] == "lora" and meta["lvla.rank"] == "2"
    for k, t in tensors.items():
        np.testing.assert_array_equal(t, q[k].astype(np.float32))
    other = lora.AdaptedLinear(6, 5, rank=2, alpha=8.0, name="model.layers.0.self_attn.q_proj", seed=9)
    x = RNG.normal(size=(3, 6)).astype(np.float32)
    other.params()["model.layers.0.self_attn.q_proj.weight"][...] = layer.params()["model.layers.0.self_attn.q_proj.weight"]
    other.params()["model.layers.0.self_attn.q_proj.bias"][...] = layer.params()["model.layers.0.self_attn.q_proj.bias"]
    other.load(path)
    np.testing.assert_array_equal(other.forward(x), layer.forward(x))
    with pytest.raises(lvla.Error, match="rank"):
        lora.AdaptedLinear(6, 5, rank=3, alpha=12.0, name="model.layers.0.self_attn.q_proj").load(path)
    with pytest.raises(lvla.Error, match="lora_alpha"):
        lora.AdaptedLinear(6, 5, rank=2, alpha=4.0, name="model.layers.0.self_attn.q_proj").load(path)
    with pytest.raises(lvla.Error, match="q_proj"):
        lora.AdaptedLinear(6, 5, rank=2, alpha=8.0, name="k_proj").load(path)
    with pytest.raises(lvla.Error, match="dual_lora"):
        lora.AdaptedLinear(6, 5, kind="dual_lora", rank=2, alpha=8.0, context_dim=3,
                           name="model.layers.0.self_attn.q_proj").load(path)
    with pytest.raises(lvla.Error, match="missing.safetensors"):
        other.load(str(tmp_path / "missing.safetensors"))
    with pytest.raises(lvla.Error, match="corrupt.bin"):
        lora.read_adapter_file(corrupt_file)
    dual = lora.AdaptedLinear(6, 5, kind="dual_lora", rank=2, context_dim=3)
    dpath = str(tmp_path / "dual.safetensors")
    dual.save(dpath)
    names = sorted(lora.read_adapter_file(dpath)[0])
    assert "proj.lora_A_short.weight" in names and "lora_gate.phi.weight" in names
    back = lora.AdaptedLinear(6, 5, kind="dual_lora", rank=2, context_dim=3, seed=5)
    back.load(dpath)
    for n in names:
        np.testing.assert_array_equal(back.params()[n], dual.params()[n])


def test_one_layer_on_two_threads():
    # calls on one layer from two threads are serialised (its GIL-free sections hold its lock,
    # never the GIL): no deadlock, and every result is what a lone call gives
    layer = lora.AdaptedLinear(16, 8, kind="dual_lora", rank=2, context_dim=4, seed=2)
    randomize(layer, DUAL)
    x = RNG.normal(size=(6, 16)).astype(np.float32)
    c = RNG.normal(size=(3, 4)).astype(np.float32)
    want = layer.forward(x, c)
    bad = []

    def work():
        for _ in range(200):
            if not np.array_equal(layer.forward(x, c), want):
                bad.append(1)
            layer.alpha(c)

    threads = [threading.Thread(target=work) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads), "the threads did not finish: a deadlock"
    assert not bad
