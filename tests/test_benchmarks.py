"""benchmarks/reference.py's table from its two sides' figures (the timing itself needs PyTorch and a GPU),
and reference_parity.py's port of the reference's weights (its comparison needs PyTorch and the reference)."""

import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import common  # noqa: E402
import reference  # noqa: E402


def test_reference_table_derives_each_algorithms_frame_from_the_sides_figures(tmp_path, monkeypatch):
    sides = {"reference": {"update_ms": 30.0, "patchail_update_ms": 70.0, "act_ms": 1.0, "torch": "t",
                           "env_ms": 4.0, "env_rendered": True, "gl": "egl", "physics_ms": 0.1},
             "ours": {"update_ms": 6.0, "patchail_update_ms": 40.0, "act_ms": 0.5, "env_ms": 1.5}}
    monkeypatch.setattr(reference, "_side", lambda args, side, **env: sides[side])
    out = tmp_path / "BENCHMARKS.md"
    monkeypatch.setattr(common, "BENCHMARKS_MD", out)
    (tmp_path / "agents").mkdir()
    (tmp_path / "agents" / "drail.py").write_text("")
    reference.main(["--reference-dir", str(tmp_path), "--env-frames", "10"])
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1:] for line in out.read_text().splitlines()
            if line.startswith("| ")}
    assert rows["update, PatchAIL-W, batch 256 (ms)"][:3] == ["70.00", "40.00", "1.8x |"]
    # LAIfO: 4 + 1 + 30 / 2 = 20 and 1.5 + 0.5 + 6 / 2 = 5; PatchAIL-W: 4 + 1 + 35 = 40 and 1.5 + 0.5 + 20 = 22
    assert rows["per frame: env + act + update / 2 (ms)"][:2] == ["20.00", "5.00"]
    assert rows["per frame, PatchAIL-W: env + act + its update / 2 (ms)"][:3] == ["40.00", "22.00", "1.8x |"]
    assert rows["a PatchAIL-W frame over a LAIfO frame, from the two sums above"][:2] == ["2.00", "4.40"]


class _TorchLike:
    """A stand-in for a torch module: state_dict() of tensors with .detach().cpu().numpy()."""

    def __init__(self, arrays):
        self._arrays = arrays

    def state_dict(self):
        wrap = lambda a: type("T", (), {"detach": lambda s: s, "cpu": lambda s: s, "numpy": lambda s: a})()
        return {k: wrap(a) for k, a in self._arrays.items()}


def test_parity_script_ports_reference_encoder_weights_to_our_layout():
    """benchmarks/reference_parity.py (which needs PyTorch and the reference) hands the reference's
    weights to our encoder: NCHW convolutions with (C, H, W) flattening, written out here with lax,
    must equal our NHWC encoder on the ported weights."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import reference_parity
    from laifo_jax.networks import Encoder

    rng = np.random.default_rng(0)
    c_in, feature = 9, 5
    sd = {}
    for i, c in enumerate((c_in, 32, 32, 32)):
        sd[f"convnet.{2 * i}.weight"] = rng.normal(0, 0.2, (32, c, 3, 3)).astype(np.float32)
        sd[f"convnet.{2 * i}.bias"] = rng.normal(0, 0.1, (32,)).astype(np.float32)
    sd["trunk.0.weight"] = rng.normal(0, 0.1, (feature, 32 * 3 * 3)).astype(np.float32)  # 20x20 in: 3x3x32 out
    sd["trunk.0.bias"] = rng.normal(0, 0.1, (feature,)).astype(np.float32)
    sd["trunk.1.weight"] = rng.normal(1, 0.1, (feature,)).astype(np.float32)
    sd["trunk.1.bias"] = rng.normal(0, 0.1, (feature,)).astype(np.float32)
    obs = rng.integers(0, 256, (2, 20, 20, c_in), dtype=np.uint8)

    x = jnp.asarray(obs.transpose(0, 3, 1, 2), jnp.float32) / 255.0 - 0.5  # the reference's NCHW forward
    for i, stride in enumerate((2, 1, 1, 1)):
        x = jax.lax.conv_general_dilated(x, sd[f"convnet.{2 * i}.weight"], (stride, stride), "VALID",
                                         dimension_numbers=("NCHW", "OIHW", "NCHW"),
                                         precision="highest")
        x = jax.nn.relu(x + sd[f"convnet.{2 * i}.bias"][None, :, None, None])
    h = jnp.dot(x.reshape(2, -1), sd["trunk.0.weight"].T, precision="highest") + sd["trunk.0.bias"]
    mean, var = h.mean(-1, keepdims=True), h.var(-1, keepdims=True)
    want = jnp.tanh((h - mean) / jnp.sqrt(var + 1e-5) * sd["trunk.1.weight"] + sd["trunk.1.bias"])

    params = reference_parity.ours_from_reference(_TorchLike(sd), "encoder")
    with jax.default_matmul_precision("highest"):
        got = Encoder(feature).apply(params, obs)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
