"""Hydra entry point: ``rldc-train`` / ``python -m rldc.train`` (see README for examples)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from rldc.config import ConfigError, register_configs

CONFIG_DIR = str(Path(__file__).resolve().parent / "conf")
log = logging.getLogger("rldc")


def _dirname(override_dirname: str) -> str:
    """Run sub-directory from the overrides ('default' when there are none); path-safe."""
    name = override_dirname or "default"
    return name.replace("/", "_")


def install() -> None:
    """Register the config schemas and the output-path resolver (idempotent)."""
    register_configs()
    if not OmegaConf.has_resolver("rldc_dirname"):
        OmegaConf.register_new_resolver("rldc_dirname", _dirname)


install()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> float:
    """Train one run; the output directory is Hydra's run (or sweep job) directory."""
    from rldc.experiment import train

    out = Path(cfg.train.resume) if cfg.train.resume else Path(HydraConfig.get().runtime.output_dir)
    try:
        summary = train(cfg, out)
    except ConfigError as err:
        print(f"rldc-train: config error: {err}", file=sys.stderr)
        sys.exit(2)
    log.info(
        "%s: eval E^effi %.2f +- %.2f bit/J over %d episodes; %d slots in %.1f s -> %s",
        summary["algo"], summary["eval_ee_mean"], summary["eval_ee_ci95"],
        summary["eval_episodes"], summary["train_slots"], summary["wall_s"], out,
    )  # fmt: skip
    return summary["eval_ee_mean"]


if __name__ == "__main__":
    main()
