"""Write docs/config-reference.md from the config schema.

    python tools/config_reference.py           # rewrite the file
    python tools/config_reference.py --check   # exit 1 if it differs from the schema

The rendering is `hmmpc_common.configdoc.render`, the catalogue of files
`hmmpc_offboard.evaluation.config_catalog.config_files`; tests/unit/test_config_reference.py
checks the committed file against them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script: the repo

from hmmpc_common.configdoc import render
from hmmpc_offboard.evaluation.config_catalog import REFERENCE_INTRO, REFERENCE_TITLE, config_files

OUT = Path(__file__).resolve().parents[1] / "docs" / "config-reference.md"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare only; exit 1 on a difference")
    args = ap.parse_args(argv)
    text = render(config_files(), title=REFERENCE_TITLE, intro=REFERENCE_INTRO)
    if args.check:
        same = OUT.exists() and OUT.read_text(encoding="utf-8") == text
        verdict = "up to date" if same else "differs: run python tools/config_reference.py"
        print(f"{OUT.name}: {verdict}")
        return 0 if same else 1
    OUT.write_text(text, encoding="utf-8")
    print(f"wrote {OUT} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
