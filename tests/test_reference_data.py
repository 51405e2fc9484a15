"""The reference tables in tests/data are the shared thesis tables, unedited (sums in its README)."""
import hashlib
import re
from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"


def test_reference_tables_match_their_recorded_sums():
    rows = re.findall(r"^\| `(thesis/[^`]+)` \| [^|]+ \| ([0-9a-f]{64}) \|$", (DATA / "README.md").read_text(), re.M)
    assert len(rows) == 6
    assert {p for p, _ in rows} == {f"thesis/{p.name}" for p in (DATA / "thesis").glob("*.csv")}
    for path, digest in rows:
        assert hashlib.sha256((DATA / path).read_bytes()).hexdigest() == digest, path
