"""Training configuration: the schema of `arsquad train CONFIG` files, loaded strictly."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from arsquad import config
from arsquad.config import check


@dataclass(frozen=True)
class ArsConfig:
    """ARS hyperparameters (Mania et al. 2018; the paper's values in configs/train/paper-*.yaml)."""

    variant: Literal["V1", "V1-t", "V2", "V2-t"] = "V2-t"  # V2: normalise states; -t: top b only
    iterations: int = 200  # the paper's "number of steps"
    n_directions: int = 16  # N
    top_directions: int = 4  # b (the -t variants; V1 and V2 use all N)
    step_size: float = 0.01  # alpha
    noise: float = 0.03  # nu, std of the exploration perturbation
    reward_shift: float = 0.0  # subtracted per step from training-rollout rewards (survival bonus)
    rollouts_per_direction: int = 1  # episodes per perturbed policy, same starts for + and -
    noise_table_size: int = 4_194_304  # float64 entries in the shared noise table

    def __post_init__(self) -> None:
        check(self.iterations >= 1, "ars.iterations", "must be >= 1")
        check(self.n_directions >= 1, "ars.n_directions", "must be >= 1")
        check(1 <= self.top_directions <= self.n_directions, "ars.top_directions", "must be in [1, n_directions]")
        check(self.step_size > 0, "ars.step_size", "must be > 0")
        check(self.noise > 0, "ars.noise", "must be > 0")
        check(self.rollouts_per_direction >= 1, "ars.rollouts_per_direction", "must be >= 1")
        check(self.noise_table_size >= 1000, "ars.noise_table_size", "must be >= 1000")

    @property
    def normalize_states(self) -> bool:
        return self.variant.startswith("V2")

    @property
    def b(self) -> int:
        """Directions used in the update: top_directions for -t variants, else all N."""
        return self.top_directions if self.variant.endswith("-t") else self.n_directions


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation of the unperturbed policy during training (stats frozen, not updated)."""

    every: int = 10  # iterations between evaluations (and always after the last)
    episodes: int = 100
    seed: int = 1_000_003  # the evaluation episodes' starts; the same for every evaluation
    success_target: float = 0.95  # --until-success stops at this success rate
    trace_episodes: int = 4  # evaluation episodes recorded by the tracer (plus the best one)

    def __post_init__(self) -> None:
        check(self.every >= 1, "eval.every", "must be >= 1")
        check(self.episodes >= 1, "eval.episodes", "must be >= 1")
        check(0 < self.success_target <= 1, "eval.success_target", "must be in (0, 1]")
        check(self.trace_episodes >= 0, "eval.trace_episodes", "must be >= 0")


@dataclass(frozen=True)
class TrainConfig:
    name: str
    task: str = "hover"  # task name or YAML path
    vehicle: str = "x500"  # vehicle preset or YAML path
    control: Literal["motors", "ctbr"] = "motors"
    randomize_init: bool = True  # randomised starts in training and evaluation
    task_overrides: dict[str, Any] = field(default_factory=dict)  # any TaskConfig field
    seed: int = 0
    ars: ArsConfig = field(default_factory=ArsConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint_every: int = 10  # iterations between checkpoints (and at every evaluation)

    def __post_init__(self) -> None:
        check(self.checkpoint_every >= 1, "checkpoint_every", "must be >= 1")


def load_train_config(name_or_path: str | Path) -> TrainConfig:
    """A shipped training config by name (e.g. `hover-x500-motors`) or a YAML path."""
    return config.load(TrainConfig, config.resolve_named(name_or_path, "train", "training config"))


def train_config_names() -> list[str]:
    return config.shipped_names("train")
