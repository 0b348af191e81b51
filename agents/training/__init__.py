"""Training of the paper's models, one stage per module, all on one loop (``loop.run_stage``).

Each stage writes its own folder of the checkpoint directory ``CKPT_DIR`` (the layout and the
file format are ``agents.checkpoints``'s, which also loads the trained models)::

    CKPT_DIR/detector/     SegmentationNet (agents.detection)         detector.py
    CKPT_DIR/embedding/    EmbeddingModel (agents.embedding)          embedding.py
    CKPT_DIR/forward/      ForwardModel (agents.forward_model)        forward.py

* ``last.pt`` after every epoch (model, optimizer, RNG states, config, versions, the dataset's
  fingerprint): ``resume=True`` continues from it with the weights of an uninterrupted run;
* ``best.pt``: the epoch the stage's validation rule picks (scored by ``evaluation.py``);
  inference loads it; a stage built on another stage's model records that model's fingerprint
  and refuses to resume or load beside a retrained one;
* ``log.csv``: one row per epoch.

Typical use::

    from agents.data import load_dataset
    from agents.training import train_detector, train_embedding, train_forward

    ds = load_dataset("data/slicing")
    train_detector(ds, "runs/emb")                  # CKPT_DIR/detector/
    train_embedding(ds, "runs/emb")                 # CKPT_DIR/embedding/
    train_forward(ds, "runs/emb")                   # CKPT_DIR/forward/
"""

from agents.training.detector import DetectorTrainConfig, train_detector
from agents.training.embedding import (
    HELD_PIECE_SAMPLE,
    SLICE_SAMPLE,
    CropSamples,
    EmbeddingTrainConfig,
    crop_samples,
    train_embedding,
)
from agents.training.forward import ForwardTrainConfig, train_forward
from agents.training.loop import StageResult, TrainingError, balanced_epoch_order

__all__ = [
    "HELD_PIECE_SAMPLE",
    "SLICE_SAMPLE",
    "CropSamples",
    "DetectorTrainConfig",
    "EmbeddingTrainConfig",
    "ForwardTrainConfig",
    "StageResult",
    "TrainingError",
    "balanced_epoch_order",
    "crop_samples",
    "train_detector",
    "train_embedding",
    "train_forward",
]
