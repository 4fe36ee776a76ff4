"""Dataset statistics: exact, mergeable, computed without decoding a single image.

``accumulator``: the mergeable accumulator and its finalized numbers (Octo's keys plus ours);
``dataset``: statistics of a dataset on disk, its content fingerprint and the cache;
``qa``: episode-level data quality (``oxe qa``), its checks in ``qa_checks``.
"""

from oxe_pipeline.stats.accumulator import HIST_BINS, QUANTILE_METHOD, StatsAccumulator
from oxe_pipeline.stats.dataset import (
    STATS_FILE,
    STATS_SCHEMA,
    STATS_TABLE,
    accumulate_split,
    compute_statistics,
    current_fingerprint,
    current_standardizer_version,
    dataset_fingerprint,
    find_datasets,
    load_statistics,
    shard_files,
    statistics_document,
    write_statistics,
    write_table,
)
from oxe_pipeline.stats.qa import FLAGS as QA_FLAGS
from oxe_pipeline.stats.qa import (
    QA_FILE,
    QA_TABLE,
    excluded_episodes,
    idle_ranges,
    load_qa,
    run_qa,
)

__all__ = [
    "HIST_BINS",
    "QA_FILE",
    "QA_FLAGS",
    "QA_TABLE",
    "QUANTILE_METHOD",
    "STATS_FILE",
    "STATS_SCHEMA",
    "STATS_TABLE",
    "StatsAccumulator",
    "accumulate_split",
    "compute_statistics",
    "current_fingerprint",
    "current_standardizer_version",
    "dataset_fingerprint",
    "excluded_episodes",
    "find_datasets",
    "idle_ranges",
    "load_qa",
    "load_statistics",
    "run_qa",
    "shard_files",
    "statistics_document",
    "write_statistics",
    "write_table",
]
