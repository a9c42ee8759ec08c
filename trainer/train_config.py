"""The training half of a run's configuration (TrainConfig): epochs, schedule, data and
augmentation. The model half is runtime/config.py's ModelConfig. Saved in every checkpoint as
"train"; a resumed run may change only RESUMABLE_CHANGES."""

from __future__ import annotations

import typing
from dataclasses import dataclass, field

from agopp.runtime.config_plain import from_plain, to_plain
from agopp.runtime.errors import AgoppError

from .augment import AugmentConfig
from .augment_sensor import SensorAugmentConfig
from .eval.predict import EVAL_SCORE_THRESHOLD
from .options import SCHEDULES
from .targets import ASSIGNERS

# Fields a resumed run may change: they do not alter what is computed.
RESUMABLE_CHANGES = ("workers", "eval_every")


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 80
    batch_size: int = 4
    lr: float = 3e-4
    weight_decay: float = 0.01
    schedule: str = "onecycle"
    workers: int = 2
    eval_every: int = 5
    max_frames: int | None = None
    use_velodyne: bool = False
    assigner: str = "nearest"
    seed: int = 0
    grad_clip_norm: float = 10.0
    eval_score_threshold: float = EVAL_SCORE_THRESHOLD
    cache_frames: bool = False
    train_split: str = "train"
    val_split: str = "val"
    # a new run gets the sensor augmentation; a saved config without the key keeps it off
    augment: AugmentConfig | None = field(default_factory=lambda: AugmentConfig(sensor=SensorAugmentConfig()))
    # ImageSets/<split>.txt whose frames get the sensor augmentation; the rest of the training
    # split only the geometric one. None: every frame. A mixed dataset's clean simulator frames
    # can keep their own sensor while its wide frames are jittered further.
    sensor_augment_split: str | None = None

    ADDED_AFTER_FORMAT_1: typing.ClassVar[tuple[str, ...]] = ("sensor_augment_split",)

    def validate(self) -> "TrainConfig":
        if self.schedule not in SCHEDULES:
            raise AgoppError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.assigner not in ASSIGNERS:
            raise AgoppError(f"assigner must be one of {ASSIGNERS}, got {self.assigner!r}")
        for name in ("epochs", "batch_size", "eval_every"):
            if getattr(self, name) < 1:
                raise AgoppError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.workers < 0:
            raise AgoppError(f"--workers must be >= 0, got {self.workers}")
        if self.max_frames is not None and self.max_frames < 1:
            raise AgoppError(f"--max-frames must be >= 1, got {self.max_frames}")
        if not self.lr > 0:
            raise AgoppError(f"--lr must be > 0, got {self.lr}")
        return self

    def to_dict(self) -> dict:
        return to_plain(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "train config") -> "TrainConfig":
        return from_plain(cls, d, source).validate()
