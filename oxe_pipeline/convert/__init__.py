"""`oxe convert` as a package: options, units, the per-episode transform, staging, the Beam pipeline."""

from oxe_pipeline.convert.options import ConvertOptions
from oxe_pipeline.convert.pipeline import ConversionResult, convert

__all__ = ["ConversionResult", "ConvertOptions", "convert"]
