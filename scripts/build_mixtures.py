"""Write mixtures/named/*.toml from shared/data/oxe_catalog/mixtures_reference.json.

The weights are facts from Octo's code (octo/data/oxe/oxe_dataset_mixes.py) and Re-Mix's learned
mixture (jhejna/remix openx/data/mixes.py), as collected in mixtures_reference.json. Rerun after
that file changes; tests/test_mixtures.py fails when the committed files no longer match it.

    .venv/bin/python scripts/build_mixtures.py [--shared ../shared]
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mixtures.mixture import named_mixture_texts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = os.path.dirname(os.path.abspath(__file__))
    parser.add_argument("--shared", default=os.path.join(here, "..", "..", "shared"))
    args = parser.parse_args()
    out_dir = os.path.join(here, "..", "mixtures", "named")
    texts = named_mixture_texts(
        os.path.join(args.shared, "data", "oxe_catalog", "mixtures_reference.json")
    )
    for name, text in texts.items():
        with open(os.path.join(out_dir, f"{name}.toml"), "w") as f:
            f.write(text)
    print(f"wrote {len(texts)} mixtures to {os.path.normpath(out_dir)}")


if __name__ == "__main__":
    main()
