"""The training stream as a package: manifest, trajectory ops, frame ops, the stream, its report."""

from oxe_pipeline.stream.training_stream import Stream, open_stream

__all__ = ["Stream", "open_stream"]
