"""Frames from rldc/envs/render.py and the scripts/render_episode.py CLI."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest
from PIL import Image

from rldc.envs import parallel_env
from rldc.envs.pettingzoo import random_actions
from rldc.envs.render import render_frame
from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator

from .conftest import load_script


def _script():
    return load_script("render_episode")


def _check_image(img: np.ndarray) -> None:
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert img.min() < 50 and img.max() > 200  # drawn content, not a blank canvas
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10  # several colours


@pytest.mark.parametrize("extra", [{}, {"no_swarm": True}])
def test_env_render_rgb_array(extra):
    env = parallel_env(render_mode="rgb_array", seed=0, K=200, T=10, **extra)
    obs, _ = env.reset(seed=0)
    first = env.render()
    _check_image(first)
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs, *_ = env.step(random_actions(env, obs, rng))
    later = env.render()
    _check_image(later)
    assert later.shape == first.shape
    assert not np.array_equal(later, first)  # requests, positions and title changed
    env.close()


def test_render_needs_rgb_array_mode():
    env = parallel_env(seed=0, K=50, T=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="rgb_array"):
        env.render()


def test_render_frame_batched_and_unbatched_record_agree():
    sim = Simulator(Scenario(K=100, T=5), batch_size=2, seed=1)
    rng = np.random.default_rng(0)
    obs = sim.observe()
    actions = {
        "er": np.zeros((2, sim.M), dtype=np.int64),
        "ap": np.zeros((2, sim.M), dtype=np.int64),
        "lt": np.array([[int(rng.choice(np.flatnonzero(m))) for m in b] for b in obs["mask_lt"]]),
        "dc": sim.leader_of.copy(),
        "ft": np.array([[int(rng.choice(np.flatnonzero(m))) for m in b] for b in obs["mask_ft"]]),
        "td": np.ones((2, sim.N), dtype=np.int64),
    }
    rec = sim.step(actions)
    img_b = render_frame(sim, b=1)
    _check_image(img_b)
    one = {k: v[1] for k, v in rec.items()}
    assert np.array_equal(img_b, render_frame(sim, b=1, record=one))
    assert not np.array_equal(img_b, render_frame(sim, b=0))
    with pytest.raises(ValueError, match="b=2"):
        render_frame(sim, b=2)


def test_render_leaves_no_pyplot_figures():
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    env = parallel_env(render_mode="rgb_array", seed=0, K=50, T=5)
    env.reset(seed=0)
    env.render()
    assert plt.get_fignums() == before
    assert matplotlib.get_backend()  # the global backend is untouched and still usable


def test_render_episode_writes_pngs(tmp_path, capsys):
    out = tmp_path / "frames"
    written = _script().main(
        ["--out", str(out), "--slots", "4", "--seed", "2", "--set", "K=150", "--set", "T=10"]
    )
    names = sorted(p.name for p in out.iterdir())
    assert names == [f"frame_{i:04d}.png" for i in range(5)]  # reset frame + one per slot
    assert [p.name for p in written] == names
    with Image.open(out / "frame_0003.png") as im:
        assert im.mode == "RGB" and im.size[0] > 100
    assert "frame_0000.png" in capsys.readouterr().out


def test_render_episode_writes_gif(tmp_path, capsys):
    out = tmp_path / "sub" / "ep.gif"
    _script().main(["--out", str(out), "--slots", "3", "--set", "K=100", "--set", "v=30"])
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 4
    assert str(out) in capsys.readouterr().out


def test_render_episode_typed_overrides_and_errors(tmp_path):
    mod = _script()
    got = mod.parse_overrides(["K=1000", "v=30", "no_swarm=true", "layout=hotspot"])
    assert got == {"K": 1000, "v": 30.0, "no_swarm": True, "layout": "hotspot"}
    assert isinstance(got["v"], float) and isinstance(got["K"], int)
    with pytest.raises(ValueError, match="nope"):
        mod.parse_overrides(["nope=1"])
    with pytest.raises(ValueError, match="K"):
        mod.parse_overrides(["K=1.5"])
    with pytest.raises(SystemExit):
        mod.main(["--out", str(tmp_path / "x"), "--slots", "20", "--set", "T=10"])
