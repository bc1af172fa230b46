"""constraints.txt pins the libraries a result records (forcelfd.provenance), once each, and
the versions docs/results.md names for its runs are the ones it pins."""

import re
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from forcelfd.provenance import LEARNING, WORLD

ROOT = Path(__file__).resolve().parents[1]


def _pins() -> dict:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        req = Requirement(line)
        specs = list(req.specifier)
        assert len(specs) == 1 and specs[0].operator == "==", f"not an exact pin: {line!r}"
        name = canonicalize_name(req.name)
        assert name not in pins, f"{req.name} pinned twice"
        pins[name] = specs[0].version
    return pins


def test_constraints_pin_every_library_a_result_records():
    pins = _pins()
    missing = [d for d in LEARNING + WORLD if d != "forcelfd" and canonicalize_name(d) not in pins]
    assert not missing, f"constraints.txt pins none of {missing}"
    assert "forcelfd" not in pins


def test_results_name_the_versions_the_constraints_pin():
    text = (ROOT / "docs" / "results.md").read_text()
    line = re.search(r"^Libraries: (.*?) \(`pip install -e \. -c constraints\.txt`", text, flags=re.M | re.S)
    assert line, "docs/results.md names no libraries for its runs"
    named = dict(item.strip().rsplit(" ", 1) for item in " ".join(line.group(1).split()).split(","))
    pins = _pins()
    assert named.pop("python")
    assert {canonicalize_name(k): v for k, v in named.items()} == {canonicalize_name(d): pins[canonicalize_name(d)]
                                                                  for d in LEARNING + WORLD if d != "forcelfd"}
