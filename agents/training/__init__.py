"""Training of the paper's models, one stage per module, all on one loop (``loop.run_stage``).

Each stage writes its own folder of the checkpoint directory ``CKPT_DIR``::

    CKPT_DIR/detector/{last.pt, best.pt, log.csv}     SegmentationNet (agents.detection)   detector.py
    CKPT_DIR/embedding/{last.pt, best.pt, log.csv}    ThicknessModel (agents.embedding)    embedding.py
    CKPT_DIR/forward/{last.pt, best.pt, log.csv}      ForwardModel (agents.forward_model)  forward.py

* ``last.pt`` after every epoch (model, optimizer, RNG states, config, versions, the dataset's
  fingerprint): ``resume=True`` continues from it with the weights of an uninterrupted run;
* ``best.pt``: the epoch the stage's validation rule picks; inference loads it
  (``load_detector``, ``load_thickness_model``, ``forward.load_forward_model``,
  ``agents.perception.load_perception``); a stage built on another stage's model records that
  model's fingerprint and refuses to resume or load beside a retrained one;
* ``log.csv``: one row per epoch.

Checkpoints are written atomically and read with checks (``checkpoints.py``): a bad one raises
``CheckpointError`` naming the file, the problem and the fix.

Typical use::

    from agents.data import load_dataset
    from agents.training import train_detector, train_embedding

    ds = load_dataset("data/slicing")
    train_detector(ds, "runs/emb")                  # CKPT_DIR/detector/
    train_embedding(ds, "runs/emb")                 # CKPT_DIR/embedding/
    train_forward(ds, "runs/emb")                   # CKPT_DIR/forward/ (agents.training.forward)
"""

from agents.training.checkpoints import (
    BEST_NAME,
    LAST_NAME,
    LOG_NAME,
    CheckpointError,
    checkpoint_dataset,
    checkpoint_dataset_fingerprint,
    dataset_fingerprint,
    read_checkpoint,
    save_checkpoint,
)
from agents.training.detector import DetectorTrainConfig, load_detector, train_detector
from agents.training.embedding import (
    HELD_PIECE_SAMPLE,
    SLICE_SAMPLE,
    CropSamples,
    EmbeddingTrainConfig,
    crop_samples,
    load_thickness_model,
    train_embedding,
)
from agents.training.forward import ForwardTrainConfig, load_forward_model, train_forward
from agents.training.loop import StageResult, TrainingError, balanced_epoch_order

__all__ = [
    "BEST_NAME",
    "HELD_PIECE_SAMPLE",
    "LAST_NAME",
    "LOG_NAME",
    "SLICE_SAMPLE",
    "CheckpointError",
    "CropSamples",
    "DetectorTrainConfig",
    "EmbeddingTrainConfig",
    "ForwardTrainConfig",
    "StageResult",
    "TrainingError",
    "balanced_epoch_order",
    "checkpoint_dataset",
    "checkpoint_dataset_fingerprint",
    "crop_samples",
    "dataset_fingerprint",
    "load_detector",
    "load_forward_model",
    "load_thickness_model",
    "read_checkpoint",
    "save_checkpoint",
    "train_detector",
    "train_embedding",
    "train_forward",
]
