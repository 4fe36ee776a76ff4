"""Build oxe_pipeline/io/catalog/oxe_catalog.json from the public reference material in ../shared.

The project's catalog is a compact restatement of facts (feature keys/shapes/dtypes, episode and
transition counts, sizes), each with the source it came from, so a fresh clone can generate
schema-faithful samples and inspect mixtures without ../shared. Rerun after ../shared changes:

    .venv/bin/python scripts/build_catalog.py [--shared ../shared]

tests/test_catalog.py fails when the committed catalog no longer matches ../shared.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from oxe_pipeline.io.catalog import build_catalog


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--shared", default=os.path.join(os.path.dirname(__file__), "..", "..", "shared")
    )
    parser.add_argument(
        "--out",
        default=os.path.join(
            os.path.dirname(__file__), "..", "oxe_pipeline", "io", "catalog", "oxe_catalog.json"
        ),
    )
    args = parser.parse_args()
    catalog = build_catalog(os.path.join(args.shared, "data", "oxe_catalog"))
    with open(args.out, "w") as f:
        json.dump(catalog, f, indent=1, sort_keys=True)
        f.write("\n")
    print(f"wrote {args.out}: {len(catalog['datasets'])} datasets")


if __name__ == "__main__":
    main()
