"""The slicing dataset (Sharma, Zhang, Kroemer 2019, III.C): images before and after every cut.

One room a job, each importing only the ones above it in this list:

* ``errors``: what can be wrong with a dataset directory (``DatasetError`` and its kinds).
* ``config``: what a collection is (``CollectConfig``), every demonstration's seeds, the splits.
* ``rows``: the row format, one row per cut (keys, dtypes, shapes), and ``CutRows``, which builds rows.
* ``store``: the on-disk format, and only it (memmaps, shards, hashes, the manifest, atomic
  publish and append, ``read_manifest``).
* ``demonstrator``: the collection protocol, the scripted demonstrator, the env it runs in, and
  ``collect_dataset`` / ``record_episode``.
* ``dataset``: the dataset API (``SlicingDataset``, ``load_dataset``).

Typical use::

    from agents.data import CollectConfig, collect_dataset, load_dataset

    path = collect_dataset("data/slicing", CollectConfig())
    ds = load_dataset(path)
    train = ds.split("train")                  # TensorDict of the training demos' rows
    rb = ds.to_replay_buffer("train", batch_size=64)
    batch = rb.sample()
"""

from agents.data.config import SPLITS, CollectConfig, demo_seed_sequence, demo_seeds, make_splits
from agents.data.dataset import SlicingDataset, load_dataset
from agents.data.demonstrator import collect_dataset, collect_demonstration, make_env, record_episode
from agents.data.errors import (
    CorruptDatasetError,
    DatasetError,
    DatasetVersionError,
    IncompleteDatasetError,
    NotADatasetError,
)
from agents.data.rows import BOX_KEYS, CutRows, row_schema
from agents.data.store import (
    APPEND_SUFFIX,
    DATA_DIR_NAME,
    DISK_KEY_ALIASES,
    FORMAT_NAME,
    FORMAT_VERSION,
    LOG_NAME,
    MANIFEST_NAME,
    PARTIAL_SUFFIX,
    append_episodes,
    content_hash,
    manifest_fingerprint,
    manifest_rows,
    partial_path,
    read_manifest,
)
from slice_env.labels import LABEL_IDS  # the label ids every manifest records (importable from here as before)

__all__ = [
    "APPEND_SUFFIX",
    "BOX_KEYS",
    "DATA_DIR_NAME",
    "DISK_KEY_ALIASES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "LABEL_IDS",
    "LOG_NAME",
    "MANIFEST_NAME",
    "PARTIAL_SUFFIX",
    "SPLITS",
    "CollectConfig",
    "CorruptDatasetError",
    "CutRows",
    "DatasetError",
    "DatasetVersionError",
    "IncompleteDatasetError",
    "NotADatasetError",
    "SlicingDataset",
    "append_episodes",
    "collect_dataset",
    "collect_demonstration",
    "content_hash",
    "demo_seed_sequence",
    "demo_seeds",
    "load_dataset",
    "make_env",
    "make_splits",
    "manifest_fingerprint",
    "manifest_rows",
    "partial_path",
    "read_manifest",
    "record_episode",
    "row_schema",
]
