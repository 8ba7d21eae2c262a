"""The 16-8-1 reward net: structure and gradients against finite differences."""

import numpy as np

from cosurg.lfd import reward_net


def test_gradients_match_finite_differences():
    rng = np.random.default_rng(0)
    n = 7
    params = {k: v.astype(np.float64) for k, v in reward_net.init_params(n, rng).items()}
    params["W3"] = rng.standard_normal(8)  # zero-initialised by default: perturb it
    params["b1"] = rng.standard_normal(16) * 0.3
    w = rng.standard_normal(n)  # loss = w . g
    g, cache = reward_net.forward(params)
    assert g.shape == (n,) and np.all(np.abs(g) < 1)
    grads = reward_net.backward(params, cache, w)
    eps = 1e-6
    for k, p in params.items():
        num = np.zeros_like(p)
        for idx in np.ndindex(p.shape):
            old = p[idx]
            p[idx] = old + eps
            up = w @ reward_net.forward(params)[0]
            p[idx] = old - eps
            down = w @ reward_net.forward(params)[0]
            p[idx] = old
            num[idx] = (up - down) / (2 * eps)
        np.testing.assert_allclose(grads[k], num, rtol=1e-5, atol=1e-8, err_msg=k)


def test_first_layer_is_an_embedding_lookup():
    rng = np.random.default_rng(1)
    params = reward_net.init_params(5, rng)
    params["W3"] = np.ones(8, np.float32)
    g, _ = reward_net.forward(params)
    onehot = np.eye(5, dtype=np.float32)
    h1 = np.maximum(onehot @ params["W1"] + params["b1"], 0)
    h2 = np.maximum(h1 @ params["W2"] + params["b2"], 0)
    np.testing.assert_allclose(g, np.tanh(h2 @ params["W3"] + params["b3"]), rtol=1e-6)
    assert params["W1"].shape == (5, 16) and params["W2"].shape == (16, 8)


def test_inward_gradients_pass_the_tanh_with_slope_1():
    # inward=True: where dg pushes g back towards 0, the gradient is that of
    # dg * z (z the tanh's input), elsewhere that of dg * g (finite differences).
    rng = np.random.default_rng(2)
    n = 8
    params = {k: v.astype(np.float64) for k, v in reward_net.init_params(n, rng).items()}
    params["W3"] = 8.0 * rng.standard_normal(8)  # saturates most states
    params["b1"] = rng.standard_normal(16) * 0.3
    onehot = np.eye(n)

    def z_of(p):
        h1 = np.maximum(onehot @ p["W1"] + p["b1"], 0)
        return np.maximum(h1 @ p["W2"] + p["b2"], 0) @ p["W3"] + p["b3"]

    g, cache = reward_net.forward(params)
    dg = np.abs(rng.standard_normal(n)) * np.sign(g) * np.resize([-1.0, 1.0], n)
    inward = dg * g < 0  # every other state
    assert inward.any() and (~inward).any() and np.abs(g[inward]).max() > 0.99

    def loss(p):
        return dg[inward] @ z_of(p)[inward] + dg[~inward] @ np.tanh(z_of(p))[~inward]

    grads = reward_net.backward(params, cache, dg, inward=True)
    exact = reward_net.backward(params, cache, dg)
    assert not np.allclose(grads["W3"], exact["W3"])
    eps = 1e-6
    for k, p in params.items():
        num = np.zeros_like(p)
        for idx in np.ndindex(p.shape):
            old = p[idx]
            p[idx] = old + eps
            up = loss(params)
            p[idx] = old - eps
            down = loss(params)
            p[idx] = old
            num[idx] = (up - down) / (2 * eps)
        np.testing.assert_allclose(grads[k], num, rtol=1e-5, atol=1e-8, err_msg=k)
