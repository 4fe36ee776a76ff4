"""`oxe qa` as an Apache Beam pipeline, on any runner `oxe convert` runs on (the DirectRunner,
Dask, Dataflow, Flink, Spark), with the same steps as the in-process run (``qa_steps``,
``qa_groups``), so the files are the same bytes::

    Create(a shard, or a dataset whose stored records hold) -> Reshuffle -> Check (a shard's
      episodes, or the stored records): (dataset, member)
    members -> (content key, episode) -> GroupByKey -> the later ones of each key: marks
    members -> (bucket key, episode, signature) -> GroupByKey -> verified near matches: marks
    CoGroupByKey(dataset: members, marks) -> PassAndWrite (the records in order through
      dataset_pass, the marks applied: oxe_qa.json, .parquet, the stored records)

The launching process reads the written documents back for the run summary. Only Create,
Reshuffle, ParDo, GroupByKey, Flatten and CoGroupByKey (GroupByKey and Flatten underneath)
are used: the DaskRunner translates those; it computes only the last transform's graph, so
everything leads into Write. Beam is imported only when a pipeline runs."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from oxe_pipeline.core import beam_runner, files
from oxe_pipeline.core.errors import OutputError
from oxe_pipeline.stats import qa_groups
from oxe_pipeline.stats import qa_steps as steps

# partitions per Dask worker: enough to spread uneven shards, few enough for the shuffles of
# GroupByKey (dask.bag: tasks per pair of partitions; measured in docs/qa_at_scale.md)
DASK_PARTITIONS_PER_WORKER = 2
# the progress bar of the launching process: a worker in this process (the in-process
# DirectRunner's) ticks it; a worker elsewhere finds it empty and counts a Beam metric only
_BAR: list = []


class _Ticks:
    """What ``check_shard`` is given as its bar on a worker: forwards to this process's bar."""

    def __init__(self):
        from apache_beam.metrics import Metrics  # lazily: only a worker of a pipeline needs it

        self.counter = Metrics.counter("oxe_qa", "episodes")

    def set_description(self, text: str) -> None:
        for bar in _BAR:
            bar.set_description(text)

    def update(self, n: int) -> None:
        self.counter.inc(n)
        for bar in _BAR:
            bar.update(n)


def _check(item: tuple, plans: dict[int, steps.DatasetPlan]):
    """(ds_id, shard job or None) -> (ds_id, member) per episode, or the stored records."""
    ds_id, job = item
    if job is None:
        yield ds_id, steps.stored_member(plans[ds_id])
        return
    for member in steps.shard_members(plans[ds_id], job, bar=_Ticks()):
        yield ds_id, member


def _exact(item: tuple, plans: dict[int, steps.DatasetPlan]):
    ds_id, member = item
    p = plans[ds_id]
    return qa_groups.exact_entries(p.name, p.path, ds_id, steps.member_records(member))


def _near(item: tuple, plans: dict[int, steps.DatasetPlan]):
    ds_id, member = item
    p = plans[ds_id]
    return qa_groups.near_entries(p.name, p.path, ds_id, steps.member_records(member))


def _write(item: tuple, plans: dict[int, steps.DatasetPlan]) -> None:
    ds_id, joined = item
    records, findings = steps.dataset_records(plans[ds_id], joined["members"])
    steps.write_dataset(plans[ds_id], records, findings, joined["marks"])


def duplicate_marks(checked, plans: dict[int, steps.DatasetPlan], verify):
    """The marks of a run's duplicates as a PCollection of (ds_id, Mark), from ``checked``, a
    PCollection of (ds_id, member) (``qa_steps.dataset_records``' members): exact duplicates
    grouped on their content key, near ones (when ``verify`` is given) on each bucket key,
    verified pairwise."""
    import apache_beam as beam

    marks = [
        checked
        | "ContentKeys" >> beam.FlatMap(_exact, plans)
        | "ByContentKey" >> beam.GroupByKey()
        | "ExactMarks" >> beam.FlatMapTuple(lambda _, members: qa_groups.exact_marks(members))
    ]
    if verify is not None:
        marks.append(
            checked
            | "BucketKeys" >> beam.FlatMap(_near, plans)
            | "ByBucket" >> beam.GroupByKey()
            | "NearMarks"
            >> beam.FlatMapTuple(lambda _, members: qa_groups.near_marks(members, verify))
        )
    return marks | "Marks" >> beam.Flatten()


def _build(pipeline, items: list, plans: dict[int, steps.DatasetPlan], verify) -> None:
    """The transforms of the run (see the module docstring), applied to ``pipeline``."""
    import apache_beam as beam

    checked = (
        pipeline
        | "Work" >> beam.Create(items)
        | "Spread" >> beam.Reshuffle()
        | "Check" >> beam.FlatMap(_check, plans)
    )
    (
        {"members": checked, "marks": duplicate_marks(checked, plans, verify)}
        | "ByDataset" >> beam.CoGroupByKey()
        | "PassAndWrite" >> beam.Map(_write, plans)
    )


def run_pipeline(
    plans: Sequence[steps.DatasetPlan],
    runner: str,
    pipeline_args: list[str],
    bar,
    verify=None,
) -> list[dict]:
    """Run the QA of the planned datasets on a Beam ``runner`` (a short name such as DaskRunner,
    or a class path) with Beam's ``pipeline_args``; out: each dataset's QA document as written,
    in plan order. ``verify``: the near-duplicate test (default ``qa_groups.near_verifier()``).

    Raises the OxeError a worker raised (naming dataset, split, episode and field), else an
    OutputError naming the pipeline's own failure."""
    import apache_beam as beam  # lazily: the in-process run needs no Beam
    from apache_beam.options.pipeline_options import PipelineOptions

    verify = verify or qa_groups.near_verifier()
    items = [(p.ds_id, job) for p in plans for job in p.jobs]
    items += [(p.ds_id, None) for p in plans if p.stored]
    light = {p.ds_id: dataclasses.replace(p, jobs=()) for p in plans}  # what workers are sent
    args = beam_runner.runner_args(runner, pipeline_args, len(items), DASK_PARTITIONS_PER_WORKER)
    pipeline = beam.Pipeline(options=PipelineOptions(args))
    _BAR[:] = [bar]
    try:
        with pipeline:
            _build(pipeline, items, light, verify)
    except Exception as exc:
        reported = beam_runner.reported_error(exc)
        if reported is not None:
            raise reported from None
        raise OutputError(
            f"the oxe qa pipeline failed ({runner}): {type(exc).__name__}: {exc}"
        ) from exc
    finally:
        _BAR.clear()
        beam_runner.release_runner(getattr(pipeline, "result", None))
    bar.update(bar.total - bar.n)  # a remote runner's workers could not tick this bar
    return [_written(p) for p in plans]


def _written(plan: steps.DatasetPlan) -> dict:
    """The QA document a worker wrote for ``plan``; OutputError when it is not this run's."""
    files.forget_listings(plan.out_dir)  # the workers wrote it after this process looked
    path = files.join(plan.out_dir, steps.QA_FILE)
    doc = files.read_json(path) if files.exists(path) else {}
    if doc.get("fingerprint") != plan.fingerprint:
        raise OutputError(
            f"dataset {plan.name}: the oxe qa pipeline finished without writing {path}"
        )
    return doc
