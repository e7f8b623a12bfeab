"""Tests for rldc.run.writers (TensorBoard + CSV round trips, resume, JSON safety) and
rldc.run.progress."""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

from rldc.run.progress import Progress
from rldc.run.progress import format_value as fmt
from rldc.run.writers import RunLogger, custom_scalars_layout, read_metrics_csv, write_json_atomic


def _events(run_dir: Path) -> EventAccumulator:
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0, "tensors": 0})
    acc.Reload()
    return acc


def _scalars(acc: EventAccumulator, tag: str) -> list[tuple[int, float]]:
    return [(e.step, e.value) for e in acc.Scalars(tag)]


def test_scalars_round_trip_tensorboard_and_csv(tmp_path: Path) -> None:
    with RunLogger(tmp_path) as log:
        for step in range(5):
            log.scalars(
                step,
                {
                    "charts/ee": 0.5 * step,  # float32-exact values
                    "losses/td": np.float32(0.25 + step),
                    "charts/count": torch.tensor(step),
                },
            )
        log.scalars(10, {"eval/ee": 1.75})  # a tag that appears late
    acc = _events(tmp_path)
    assert _scalars(acc, "charts/ee") == [(s, 0.5 * s) for s in range(5)]
    assert _scalars(acc, "losses/td") == [(s, 0.25 + s) for s in range(5)]
    assert _scalars(acc, "charts/count") == [(s, float(s)) for s in range(5)]
    assert _scalars(acc, "eval/ee") == [(10, 1.75)]

    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0] == "step,tag,value,wall_time"
    assert len(lines) == 1 + 3 * 5 + 1
    metrics = read_metrics_csv(tmp_path / "metrics.csv")
    assert metrics["charts/ee"] == [(s, 0.5 * s) for s in range(5)]
    assert metrics["eval/ee"] == [(10, 1.75)]
    assert read_metrics_csv(tmp_path) == metrics  # a run dir works too


def test_csv_keeps_full_float_precision(tmp_path: Path) -> None:
    with RunLogger(tmp_path, tensorboard=False) as log:
        log.scalars(3, {"charts/x": 0.1 + 0.2, "charts/big": 1.2345678901234e12})
    metrics = read_metrics_csv(tmp_path / "metrics.csv")
    assert metrics == {"charts/x": [(3, 0.1 + 0.2)], "charts/big": [(3, 1.2345678901234e12)]}
    assert not list(tmp_path.glob("events.out.tfevents.*"))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, np.float64("nan")])
def test_non_finite_scalar_refused_naming_tag(tmp_path: Path, bad: float) -> None:
    with RunLogger(tmp_path, tensorboard=False) as log:
        with pytest.raises(ValueError, match="losses/q"):
            log.scalars(1, {"charts/ok": 1.0, "losses/q": bad})
    # validation happens before writing: not even the good tag got a row
    assert read_metrics_csv(tmp_path / "metrics.csv") == {}
    assert "nan" not in (tmp_path / "metrics.csv").read_text().lower()


@pytest.mark.parametrize("bad", ["1.0", [1.0], None, np.zeros(2), torch.zeros(2)])
def test_non_number_scalar_refused_naming_tag(tmp_path: Path, bad: object) -> None:
    with RunLogger(tmp_path, tensorboard=False) as log:
        with pytest.raises(ValueError, match="charts/bad"):
            log.scalars(0, {"charts/bad": bad})


def test_bad_step_refused(tmp_path: Path) -> None:
    with RunLogger(tmp_path, tensorboard=False) as log:
        for step in (-1, 1.5, "3"):
            with pytest.raises(ValueError, match="step"):
                log.scalars(step, {"a": 1.0})  # type: ignore[arg-type]


def test_fresh_run_overwrites_csv(tmp_path: Path) -> None:
    with RunLogger(tmp_path, tensorboard=False) as log:
        log.scalars(0, {"a": 1.0})
    with RunLogger(tmp_path, tensorboard=False) as log:
        log.scalars(0, {"b": 2.0})
    assert read_metrics_csv(tmp_path) == {"b": [(0, 2.0)]}


def test_resume_with_purge_step_drops_later_rows(tmp_path: Path) -> None:
    with RunLogger(tmp_path) as log:
        for step in range(10):
            log.scalars(step, {"charts/ee": float(step)})
        log.scalars(7, {"eval/ee": 70.0})
    # Event files sort by name: <seconds>.<host>.<pid>.<writer counter>. Within one second the
    # counter decides and "10" sorts before "9" (a resume is never that fast outside a test).
    time.sleep(1.0 - time.time() % 1.0 + 0.01)
    with RunLogger(tmp_path, purge_step=5) as log:
        assert log.last_step == 4
        for step in range(5, 8):
            log.scalars(step, {"charts/ee": 100.0 + step})
    expected = [(s, float(s)) for s in range(5)] + [(s, 100.0 + s) for s in range(5, 8)]
    metrics = read_metrics_csv(tmp_path)
    assert metrics["charts/ee"] == expected
    assert "eval/ee" not in metrics
    # TensorBoard hides the interrupted run's events at step >= purge_step
    assert _scalars(_events(tmp_path), "charts/ee") == expected


def test_resume_tolerates_truncated_last_csv_line(tmp_path: Path) -> None:
    with RunLogger(tmp_path, tensorboard=False) as log:
        log.scalars(0, {"a": 1.0})
        log.scalars(1, {"a": 2.0})
    csv_path = tmp_path / "metrics.csv"
    csv_path.write_text(csv_path.read_text() + "2,a,3.")  # killed mid-write
    assert read_metrics_csv(csv_path) == {"a": [(0, 1.0), (1, 2.0)]}
    with RunLogger(tmp_path, purge_step=2, tensorboard=False) as log:
        log.scalars(2, {"a": 5.0})
    assert read_metrics_csv(csv_path) == {"a": [(0, 1.0), (1, 2.0), (2, 5.0)]}


def test_malformed_csv_line_names_file_and_line(tmp_path: Path) -> None:
    csv_path = tmp_path / "metrics.csv"
    csv_path.write_text("step,tag,value,wall_time\n0,a,x,1.0\n1,a,2.0,1.0\n")
    with pytest.raises(ValueError, match=r"metrics.csv line 2"):
        read_metrics_csv(csv_path)


def test_hparams_land_in_same_run_dir(tmp_path: Path) -> None:
    with RunLogger(tmp_path) as log:
        log.scalars(3, {"eval/ee": 2.5})
        log.hparams(
            {"lr": 1e-3, "algo": "rldc", "env": {"n_uav": 4, "layout": [1, 2]}, "flag": True},
            {"eval/ee": 2.5, "hparam/final_ee": 4.0},
        )
    assert [p.name for p in tmp_path.iterdir() if p.is_dir()] == []
    acc = _events(tmp_path)
    content = acc.PluginTagToContent("hparams")
    assert {"_hparams_/experiment", "_hparams_/session_start_info"} <= set(content)
    start = plugin_data_pb2.HParamsPluginData.FromString(
        content["_hparams_/session_start_info"]
    ).session_start_info
    assert start.hparams["lr"].number_value == 1e-3
    assert start.hparams["algo"].string_value == "rldc"
    assert start.hparams["env.n_uav"].number_value == 4
    assert start.hparams["env.layout"].string_value == "[1, 2]"
    assert start.hparams["flag"].number_value == 1  # torch's summary stores bools as 0/1
    experiment = plugin_data_pb2.HParamsPluginData.FromString(
        content["_hparams_/experiment"]
    ).experiment
    assert {m.name.tag for m in experiment.metric_infos} == {"eval/ee", "hparam/final_ee"}
    # metric scalars exist; an identical already-logged (step, value) is not duplicated
    assert _scalars(acc, "eval/ee") == [(3, 2.5)]
    assert _scalars(acc, "hparam/final_ee") == [(3, 4.0)]
    assert read_metrics_csv(tmp_path)["hparam/final_ee"] == [(3, 4.0)]


def test_hparams_refuse_nan_metric(tmp_path: Path) -> None:
    with RunLogger(tmp_path) as log:
        with pytest.raises(ValueError, match="hparam/ee"):
            log.hparams({"lr": 0.1}, {"hparam/ee": float("nan")})
        with pytest.raises(ValueError, match="'lr'"):
            log.hparams({"lr": float("inf")}, {"hparam/ee": 1.0})


def test_text_and_custom_scalars(tmp_path: Path) -> None:
    with RunLogger(tmp_path) as log:
        log.text("config", "lr: 0.1")
        custom_scalars_layout(log, {"energy": {"EE": ["charts/ee", "eval/ee.*"]}})
        log.scalars(0, {"charts/ee": 1.0})
    acc = _events(tmp_path)
    assert "config/text_summary" in acc.PluginTagToContent("text")
    assert acc.PluginTagToContent("custom_scalars")
    with pytest.raises(ValueError, match="energy"):
        custom_scalars_layout(log, {"energy": {"EE": "charts/ee"}})
    # csv-only logger: layout is validated, nothing written
    with RunLogger(tmp_path / "csv", tensorboard=False) as log2:
        custom_scalars_layout(log2, {"energy": {"EE": ["charts/ee"]}})
        log2.text("config", "ignored")


def test_closed_logger_refuses(tmp_path: Path) -> None:
    log = RunLogger(tmp_path, tensorboard=False)
    log.close()
    log.close()
    with pytest.raises(RuntimeError, match="closed"):
        log.scalars(0, {"a": 1.0})


def test_write_json_atomic_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "summary.json"
    data = {
        "ee": np.float32(2.5),
        "n": np.int64(3),
        "curve": np.arange(3, dtype=np.float64),
        "t": torch.tensor([1.5, 2.0]),
        "nested": {"ok": True, "path": Path("a/b"), "none": None},
    }
    write_json_atomic(path, data)
    assert json.loads(path.read_text()) == {
        "ee": 2.5,
        "n": 3,
        "curve": [0.0, 1.0, 2.0],
        "t": [1.5, 2.0],
        "nested": {"ok": True, "path": "a/b", "none": None},
    }
    assert [p.name for p in path.parent.iterdir()] == ["summary.json"]


@pytest.mark.parametrize(
    ("data", "where"),
    [
        ({"eval": {"ee": [1.0, float("nan")]}}, r"eval\.ee\[1\]"),
        ({"x": np.array([1.0, np.inf])}, r"x\[1\]"),
        ({"y": np.float64("-inf")}, "y"),
    ],
)
def test_write_json_atomic_refuses_non_finite(tmp_path: Path, data: dict, where: str) -> None:
    path = tmp_path / "out.json"
    write_json_atomic(path, {"old": 1})
    with pytest.raises(ValueError, match=where):
        write_json_atomic(path, data)
    assert json.loads(path.read_text()) == {"old": 1}  # previous file intact
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]  # no tmp left


def test_write_json_atomic_refuses_unserialisable(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match=r"a\.b"):
        write_json_atomic(tmp_path / "x.json", {"a": {"b": object()}})
    assert list(tmp_path.iterdir()) == []


def test_format_value() -> None:
    assert fmt(312.5) == "312.5"
    assert fmt(12345.6) == "12346"
    assert fmt(0.012345) == "0.01235"  # rounds half-even in binary; 4 significant digits
    assert fmt(1.0) == "1"
    assert fmt(0.0) == "0"
    assert fmt(2.5e7) == "2.500e+07"
    assert fmt(7) == "7"
    assert fmt(np.float32(0.5)) == "0.5"
    assert fmt(float("nan")) == "n/a"
    assert fmt(float("inf")) == "n/a"
    assert fmt("x") == "x"


def test_progress_disabled_logs_lines(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="rldc")
    with Progress(25, enabled=False, desc="episode", every=10, units={"ee": "bit/J"}) as p:
        for i in range(25):
            p.update(ee=312.5 if i != 12 else float("nan"), loss=np.float32(0.25))
    messages = [r.getMessage() for r in caplog.records if r.name == "rldc"]
    assert messages == [
        "episode 10/25 ee=312.5 bit/J loss=0.25",
        "episode 20/25 ee=312.5 bit/J loss=0.25",
        "episode 25/25 ee=312.5 bit/J loss=0.25",
    ]


def test_progress_shows_na_and_final_line_once(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="rldc")
    p = Progress(100, enabled=False, desc="episode", every=10)
    for _ in range(3):
        p.update(ee=float("nan"))
    p.close()
    p.close()
    messages = [r.getMessage() for r in caplog.records if r.name == "rldc"]
    assert messages == ["episode 3/100 ee=n/a"]
    assert all("nan" not in m.lower() for m in messages)


def test_progress_auto_enable(monkeypatch: pytest.MonkeyPatch) -> None:
    class Tty:
        def __init__(self, tty: bool) -> None:
            self.tty = tty
            self.text = ""

        def isatty(self) -> bool:
            return self.tty

        def write(self, s: str) -> int:
            self.text += s
            return len(s)

        def flush(self) -> None:
            pass

    monkeypatch.delenv("RLDC_PROGRESS", raising=False)
    assert not Progress(5, stream=Tty(False)).enabled
    tty = Tty(True)
    p = Progress(5, stream=tty, desc="episode")
    assert p.enabled
    p.update(2, ee=float("nan"))
    p.close()
    assert "ee=n/a" in tty.text and "nan" not in tty.text.lower()
    monkeypatch.setenv("RLDC_PROGRESS", "0")
    assert not Progress(5, stream=Tty(True)).enabled
    monkeypatch.setenv("RLDC_PROGRESS", "1")
    p = Progress(5, stream=Tty(False))
    assert p.enabled
    p.close()
    assert not Progress(5, enabled=False, stream=Tty(True)).enabled
    monkeypatch.setenv("RLDC_PROGRESS", "maybe")
    with pytest.raises(ValueError, match="RLDC_PROGRESS"):
        Progress(5)


def _families(run_dir: Path) -> set[str]:
    return {tag.split("/")[0] for tag in _events(run_dir).Tags()["scalars"]}


def test_each_learner_logs_only_its_own_tag_families(tmp_path: Path) -> None:
    """A DQN run writes no ``tables/...`` (a Q-table's size); a tabular run does, and no DQN
    families (losses, replay, ...)."""
    from rldc.run.experiment import train

    base = {"env": {"M": 2, "N": 4, "K": 60, "W": 900.0}, "train": {"episodes": 1, "slots": 5},
            "eval": {"episodes": 1}, "progress": "off"}  # fmt: skip
    dqn = {**base, "learner": {"kind": "dqn", "warmup": 20, "batch_size": 16,
                               "buffer_size": 200, "hidden": [16]}}  # fmt: skip
    train(dqn, tmp_path / "dqn")
    train(base, tmp_path / "tabular")
    deep, tab = _families(tmp_path / "dqn"), _families(tmp_path / "tabular")
    assert "tables" not in deep and {"charts", "eval", "losses", "replay", "q"} <= deep, deep
    assert "tables" in tab and not {"losses", "replay", "q", "grad_norm"} & tab, tab
