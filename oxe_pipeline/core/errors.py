"""Errors that name what went wrong and where: dataset, split, episode, field."""

from __future__ import annotations


class OxeError(Exception):
    """Base class: every error the CLI reports as a clean one-line message (exit code 2)."""

    exit_code = 2


class SourceError(OxeError):
    """The source directory is not a readable TFDS/RLDS dataset."""


class SpecError(OxeError):
    """A standardizer (built-in or user spec file) is malformed or does not fit the source."""


class EpisodeError(OxeError):
    """One episode cannot be standardized. Carries where it happened, for reports."""

    def __init__(
        self,
        reason: str,
        *,
        dataset: str = "?",
        split: str = "?",
        episode: str = "?",
        field: str | None = None,
    ):
        self.reason = reason
        self.dataset = dataset
        self.split = split
        self.episode = episode
        self.field = field
        super().__init__(self._message())

    def __reduce__(self):
        """Pickle with the location (a Beam or Dask worker hands the error back pickled)."""
        return (
            _episode_error,
            (self.reason, self.dataset, self.split, self.episode, self.field),
        )

    def _message(self) -> str:
        where = f"dataset {self.dataset!r}, split {self.split!r}, episode {self.episode}"
        field = f", field {self.field!r}" if self.field else ""
        return f"{where}{field}: {self.reason}"

    def located(self, *, dataset=None, split=None, episode=None) -> EpisodeError:
        """Return a copy with the missing location parts filled in."""
        return EpisodeError(
            self.reason,
            dataset=dataset if self.dataset == "?" and dataset else self.dataset,
            split=split if self.split == "?" and split else self.split,
            episode=episode if self.episode == "?" and episode else self.episode,
            field=self.field,
        )

    def as_record(self) -> dict:
        """JSON-ready {dataset, split, episode, field, reason} for bad-episode reports."""
        return {
            "dataset": self.dataset,
            "split": self.split,
            "episode": self.episode,
            "field": self.field,
            "reason": self.reason,
        }


def _episode_error(reason, dataset, split, episode, field) -> EpisodeError:
    return EpisodeError(reason, dataset=dataset, split=split, episode=episode, field=field)


class OutputError(OxeError):
    """The output location is unusable (exists, locked, holds another dataset, not writable)."""


class UnknownDatasetError(OxeError):
    """A dataset name no registry knows."""


class RejectedDatasetError(OxeError):
    """A dataset the registry knows and deliberately does not standardize, with the reason."""


class StorageError(OxeError):
    """A file or object cannot be read or written: missing bucket or object, no credentials,
    permission denied, or a transient error that outlasted the retries. Names the object."""
