"""Regenerate the field tables (and the version in the title) of schemas/README.md from the schema files.

    python tools/schema_doc.py          # rewrite the tables in place
    python tools/schema_doc.py --check  # exit 1 when the README is stale (used by the tests)
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from hahoi_batch import schema

README = Path(__file__).resolve().parents[1] / "schemas" / "README.md"


def table(name: str) -> str:
    spec = schema.table_spec(name)
    rows = ["| column | type | null | unit | meaning |", "|---|---|---|---|---|"]
    for f in spec["fields"]:
        rows.append(f"| `{f['name']}` | `{f['type']}` | {'yes' if f['nullable'] else 'no'} | {f.get('unit', '')} | {f['description']} |")
    return "\n".join(rows)


def render(text: str) -> str:
    text = re.sub(r"^(# .*\(version )[0-9.]+(\))", rf"\g<1>{schema.SCHEMA_VERSION}\g<2>", text, count=1, flags=re.M)
    for name in ("frames", "sequences"):
        begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end), f"{begin}\n{table(name)}\n{end}", text, flags=re.S)
    return text


if __name__ == "__main__":
    current = README.read_text(encoding="utf-8")
    new = render(current)
    if "--check" in sys.argv:
        sys.exit(0 if new == current else 1)
    README.write_text(new, encoding="utf-8")
