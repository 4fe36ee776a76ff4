"""Dataset statistics: exact, mergeable, computed without decoding a single image.

``accumulator``: the mergeable accumulator and its finalized numbers (Octo's keys plus ours);
``dataset``: statistics of a dataset on disk, its content fingerprint and the cache.
"""

from oxe_pipeline.stats.accumulator import HIST_BINS, QUANTILE_METHOD, StatsAccumulator
from oxe_pipeline.stats.dataset import (
    STATS_FILE,
    STATS_SCHEMA,
    STATS_TABLE,
    accumulate_split,
    compute_statistics,
    current_standardizer_version,
    dataset_fingerprint,
    find_datasets,
    load_statistics,
    shard_files,
    statistics_document,
    write_statistics,
    write_table,
)

__all__ = [
    "HIST_BINS",
    "QUANTILE_METHOD",
    "STATS_FILE",
    "STATS_SCHEMA",
    "STATS_TABLE",
    "StatsAccumulator",
    "accumulate_split",
    "compute_statistics",
    "current_standardizer_version",
    "dataset_fingerprint",
    "find_datasets",
    "load_statistics",
    "shard_files",
    "statistics_document",
    "write_statistics",
    "write_table",
]
