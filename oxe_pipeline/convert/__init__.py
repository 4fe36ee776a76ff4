"""`oxe convert` as a package: options, units, the per-episode transform, staging, the Beam pipeline."""

from oxe_pipeline.convert.pipeline import ConversionResult, ConvertOptions, convert

__all__ = ["ConversionResult", "ConvertOptions", "convert"]
