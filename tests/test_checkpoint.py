"""Tests for rldc.run.checkpoint: round trips, corruption, meta checks, atomicity, fingerprints."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from rldc.run.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    config_fingerprint,
    load_checkpoint,
    numpy_rng_state,
    save_checkpoint,
    set_numpy_rng_state,
    set_torch_rng_state,
    torch_rng_state,
)

META = {"algo": "rldc_q", "seed": 3, "config_fingerprint": "abc"}


def _payload() -> dict:
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    rng = np.random.default_rng(7)
    return {
        "episode": 12,
        "returns": np.linspace(0.0, 1.0, 5),
        "q_table": {b"\x00\x01": np.array([1.0, 2.0]), b"\x02": np.zeros(3, dtype=np.float32)},
        "net": net.state_dict(),
        "np_rng": numpy_rng_state(rng),
        "torch_rng": torch_rng_state(),
        "py_rng": random.Random(5).getstate(),
    }


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    payload = _payload()
    save_checkpoint(path, payload, meta=META)
    meta, loaded = load_checkpoint(path, expect_meta={"algo": "rldc_q", "seed": 3})
    assert meta == META
    assert loaded["episode"] == 12
    np.testing.assert_array_equal(loaded["returns"], payload["returns"])
    assert set(loaded["q_table"]) == {b"\x00\x01", b"\x02"}
    np.testing.assert_array_equal(loaded["q_table"][b"\x00\x01"], [1.0, 2.0])
    assert loaded["q_table"][b"\x02"].dtype == np.float32
    for key, tensor in payload["net"].items():
        assert torch.equal(loaded["net"][key], tensor)
    assert loaded["py_rng"] == payload["py_rng"]
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]
    raw = torch.load(path, weights_only=False)
    assert raw["format_version"] == FORMAT_VERSION


def test_rng_states_reproduce_next_draws(tmp_path: Path) -> None:
    rng = np.random.default_rng(123)
    rng.random(10)
    torch.manual_seed(42)
    torch.rand(4)
    py = random.Random(9)
    path = tmp_path / "rng.pt"
    save_checkpoint(
        path,
        {"np": numpy_rng_state(rng), "torch": torch_rng_state(), "py": py.getstate()},
        meta={},
    )
    expected_np, expected_torch, expected_py = rng.random(5), torch.rand(5), py.random()

    _, payload = load_checkpoint(path)
    other = np.random.default_rng(0)
    set_numpy_rng_state(other, payload["np"])
    set_torch_rng_state(payload["torch"])
    py2 = random.Random()
    py2.setstate(payload["py"])
    np.testing.assert_array_equal(other.random(5), expected_np)
    assert torch.equal(torch.rand(5), expected_torch)
    assert py2.random() == expected_py


def test_numpy_rng_state_is_a_copy_and_checks_generator_type() -> None:
    rng = np.random.default_rng(1)
    state = numpy_rng_state(rng)
    first = rng.random()
    set_numpy_rng_state(rng, state)
    assert rng.random() == first
    with pytest.raises(CheckpointError, match="PCG64"):
        set_numpy_rng_state(np.random.Generator(np.random.MT19937(0)), state)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match=r"nope\.pt does not exist"):
        load_checkpoint(path)


def test_truncated_file_refused(tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, _payload(), meta=META)
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 5, 0):
        path.write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match="is corrupt or truncated") as info:
            load_checkpoint(path)
        assert str(path) in str(info.value)


def test_garbage_file_refused(tmp_path: Path) -> None:
    path = tmp_path / "garbage.pt"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(path)
    path.write_text("hello, not a checkpoint\n")
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(path)


def test_foreign_torch_file_and_wrong_version_refused(tmp_path: Path) -> None:
    path = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, path)
    with pytest.raises(CheckpointError, match="not an rldc checkpoint"):
        load_checkpoint(path)
    torch.save({"format_version": 99, "meta": {}, "payload": {}}, path)
    with pytest.raises(CheckpointError, match="format version 99"):
        load_checkpoint(path)


def test_meta_mismatch_names_key(tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"x": 1}, meta=META)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path, expect_meta={"algo": "rldc_q", "seed": 4})
    assert str(info.value) == f"checkpoint {path} was written for seed=3, this run has seed=4"
    with pytest.raises(CheckpointError, match="config_fingerprint='abc'.*config_fingerprint='xyz'"):
        load_checkpoint(path, expect_meta={"config_fingerprint": "xyz"})
    with pytest.raises(CheckpointError, match="written without n_uav"):
        load_checkpoint(path, expect_meta={"n_uav": 4})


def test_failed_save_keeps_previous_checkpoint(tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"episode": 1, "arr": np.ones(3)}, meta=META)
    before = path.read_bytes()
    with pytest.raises(CheckpointError, match="cannot save checkpoint"):
        save_checkpoint(path, {"episode": 2, "bad": lambda x: x}, meta=META)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]
    _, payload = load_checkpoint(path)
    assert payload["episode"] == 1


def test_save_overwrites_atomically(tmp_path: Path) -> None:
    path = tmp_path / "nested" / "ckpt.pt"
    save_checkpoint(path, {"episode": 1}, meta=META)
    save_checkpoint(path, {"episode": 2}, meta=META)
    assert load_checkpoint(path)[1] == {"episode": 2}
    assert [p.name for p in path.parent.iterdir()] == ["ckpt.pt"]


def test_config_fingerprint() -> None:
    cfg = {
        "seed": 1,
        "env": {"n_uav": 4, "area": [100.0, 100.0]},
        "train": {"episodes": 200, "resume": False, "lr": 0.1},
    }
    base = config_fingerprint(cfg)
    assert len(base) == 64 and base == config_fingerprint(dict(reversed(list(cfg.items()))))
    ignore = ("train.episodes", "train.resume", "not.there")
    extended = {**cfg, "train": {"episodes": 500, "resume": True, "lr": 0.1}}
    assert config_fingerprint(extended, ignore) == config_fingerprint(cfg, ignore)
    assert config_fingerprint(extended) != base
    for changed in (
        {**cfg, "seed": 2},
        {**cfg, "train": {"episodes": 200, "resume": False, "lr": 0.2}},
        {**cfg, "env": {"n_uav": 5, "area": [100.0, 100.0]}},
        {**cfg, "env": {"n_uav": 4, "area": [100.0, 101.0]}},
    ):
        assert config_fingerprint(changed, ignore) != config_fingerprint(cfg, ignore)
    # numpy scalars hash like python numbers; the ignore list does not mutate the input
    assert config_fingerprint({**cfg, "seed": np.int64(1)}) == base
    assert cfg["train"]["episodes"] == 200


def test_config_fingerprint_omegaconf() -> None:
    omegaconf = pytest.importorskip("omegaconf")
    plain = {"env": {"n_uav": 4}, "train": {"episodes": 10, "steps": "${env.n_uav}"}}
    cfg = omegaconf.OmegaConf.create(plain)
    resolved = {"env": {"n_uav": 4}, "train": {"episodes": 10, "steps": 4}}
    assert config_fingerprint(cfg) == config_fingerprint(resolved)
    assert config_fingerprint(cfg, ["train.episodes"]) == config_fingerprint(
        {"env": {"n_uav": 4}, "train": {"steps": 4}}
    )


def test_large_arrays_compressed_exactly(tmp_path: Path) -> None:
    """Tabular Q tables (mostly zeros) are stored compressed and come back bit for bit."""
    rng = np.random.default_rng(0)
    q = np.zeros((20_000, 8))
    q[rng.integers(0, 20_000, 2_000), rng.integers(0, 8, 2_000)] = rng.normal(size=2_000)
    keys = rng.integers(0, 4, (20_000, 30), dtype=np.uint8)
    payload = {"tables": [{"keys": keys, "q": q}], "t": (np.arange(3), q[:1])}
    path = tmp_path / "c.pt"
    save_checkpoint(path, payload, meta=META)
    assert path.stat().st_size < (q.nbytes + keys.nbytes) / 5
    _, back = load_checkpoint(path)
    t = back["tables"][0]
    assert t["q"].dtype == q.dtype and t["q"].shape == q.shape and t["q"].tobytes() == q.tobytes()
    np.testing.assert_array_equal(t["keys"], keys)
    assert isinstance(back["t"], tuple) and back["t"][0].tolist() == [0, 1, 2]
